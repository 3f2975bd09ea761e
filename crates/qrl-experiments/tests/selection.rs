//! Policy selection by validation (`train.select_every`): what it records, that the
//! exported policy is the chosen one, that it is refused where it would be meaningless,
//! and that a resumed run selects exactly as an uninterrupted one.

use std::path::PathBuf;

use qrl_experiments::run::{self, TrainOptions};
use qrl_experiments::selection::SelectionRecord;
use qrl_experiments::{ExperimentConfig, ExperimentError, eval, presets};

mod common;
use common::TINY;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("qrl-select-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A tiny one-qubit run (seconds in the dev profile) with a validation round every 4 of 12
/// trajectories.
fn tiny(extra: &[&str]) -> ExperimentConfig {
    // The CLI tests' tiny run (`--set` pairs), 12 trajectories instead of 8.
    let mut sets: Vec<String> = TINY
        .iter()
        .filter(|s| **s != "--set")
        .chain(&[
            "train.trajectories=12",
            "train.select_every=4",
            "train.select_trajectories=6",
        ])
        .map(|s| s.to_string())
        .collect();
    sets.extend(extra.iter().map(|s| s.to_string()));
    presets::load("single_qubit_quick", &sets).unwrap()
}

fn quiet(dir: &std::path::Path) -> TrainOptions {
    let mut o = TrainOptions::new(dir);
    o.verbosity = qrl_experiments::observers::Verbosity::Quiet;
    o
}

fn record(dir: &std::path::Path) -> SelectionRecord {
    serde_json::from_slice(&std::fs::read(dir.join("selection.json")).unwrap()).unwrap()
}

#[test]
fn the_exported_policy_is_the_best_scoring_round() {
    for by in ["return", "metric"] {
        best_round_is_exported(by);
    }
}

fn best_round_is_exported(by: &str) {
    let config = tiny(&[&format!("train.select_by={by}")]);
    let dir = tmp(&format!("best-{by}"));
    let outcome = run::train(&config, &quiet(&dir)).unwrap();
    let rec = record(&dir);
    assert_eq!(outcome.selection.as_ref(), Some(&rec));
    assert_eq!(rec.criterion.as_str(), by);
    // Rounds after 4, 8 and 12 trajectories.
    let at: Vec<usize> = rec.rounds.iter().map(|r| r.trajectories).collect();
    assert_eq!(at, [4, 8, 12]);
    let best = rec.best_round().unwrap();
    let score = |r: &qrl_experiments::selection::ValidationRound| {
        if by == "return" {
            r.mean_return
        } else {
            r.mean_metric
        }
    };
    assert!(
        rec.rounds.iter().all(|r| score(r) <= score(best)),
        "{rec:?}"
    );
    // The first round that reaches the best score is the chosen one.
    let first_best = rec
        .rounds
        .iter()
        .position(|r| score(r) == score(best))
        .unwrap();
    assert_eq!(rec.best, Some(first_best));
    // The exported policy scores the chosen round's return again on the validation seed.
    let mut policy = run::load_policy(&dir.join("policy.safetensors")).unwrap();
    let env_cfg = qrl_experiments::envs::env_config(&config.env).unwrap();
    let again = eval::evaluate(
        &mut policy,
        &env_cfg,
        &config.device,
        6,
        config.train.select_seed,
        config.eval.batch,
    )
    .unwrap();
    assert_eq!(again.mean_return, best.mean_return);
    // The last policy is kept beside it, and it scores the last round's return.
    let mut last = run::load_policy(&dir.join("policy_last.safetensors")).unwrap();
    let last_score = eval::evaluate(
        &mut last,
        &env_cfg,
        &config.device,
        6,
        config.train.select_seed,
        config.eval.batch,
    )
    .unwrap();
    assert_eq!(last_score.mean_return, rec.rounds[2].mean_return);
    // The evaluation is of the chosen policy.
    let eval_json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("eval.json")).unwrap()).unwrap();
    let evaluated = eval::evaluate(
        &mut run::load_policy(&dir.join("policy.safetensors")).unwrap(),
        &env_cfg,
        &config.device,
        config.eval.trajectories,
        config.eval.seed,
        config.eval.batch,
    )
    .unwrap();
    assert_eq!(eval_json["agent"]["mean"].as_f64(), Some(evaluated.mean));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn selection_does_not_change_training() {
    // The same seed with and without selection trains the same agent: the last policies
    // hold identical tensors, byte for byte (their metadata differ in the digest of their
    // run's configuration, which selects or not).
    let with = tmp("with");
    let without = tmp("without");
    run::train(&tiny(&[]), &quiet(&with)).unwrap();
    run::train(&tiny(&["train.select_every=0"]), &quiet(&without)).unwrap();
    let tensors = |path: std::path::PathBuf| {
        let bytes = std::fs::read(path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut v: Vec<(String, Vec<u8>)> = st
            .iter()
            .map(|(n, t)| (n.to_owned(), t.data().to_vec()))
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        tensors(with.join("policy_last.safetensors")),
        tensors(without.join("policy.safetensors"))
    );
    assert!(!without.join("selection.json").exists());
    assert!(!without.join("policy_last.safetensors").exists());
    for d in [with, without] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn a_resumed_run_selects_as_an_uninterrupted_one() {
    let config = tiny(&[]);
    let whole = tmp("whole");
    run::train(&config, &quiet(&whole)).unwrap();
    let parts = tmp("parts");
    let mut first = quiet(&parts);
    first.stop_after = Some(6);
    first.evaluate = false;
    let stopped = run::train(&config, &first).unwrap();
    assert!(!stopped.finished);
    let mut rest = quiet(&parts);
    rest.resume = true;
    run::train(&config, &rest).unwrap();
    assert_eq!(record(&parts), record(&whole));
    for f in ["policy.safetensors", "policy_last.safetensors", "eval.json"] {
        assert_eq!(
            std::fs::read(parts.join(f)).unwrap(),
            std::fs::read(whole.join(f)).unwrap(),
            "{f}"
        );
    }
    for d in [whole, parts] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn meaningless_selections_are_refused_naming_the_key() {
    let names = |sets: &[&str]| match presets::load(
        "single_qubit_quick",
        &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
    ) {
        Err(ExperimentError::InvalidValue { key, .. }) => key,
        other => panic!("expected a refusal, got {other:?}"),
    };
    assert_eq!(
        names(&["train.select_every=100", "train.select_trajectories=0"]),
        "train.select_trajectories"
    );
    assert_eq!(
        names(&["train.select_every=100", "train.select_seed=424242"]),
        "train.select_seed"
    );
    // Off, the seeds may coincide.
    assert!(
        presets::load(
            "single_qubit_quick",
            &["train.select_seed=424242".to_owned()]
        )
        .is_ok()
    );
}
