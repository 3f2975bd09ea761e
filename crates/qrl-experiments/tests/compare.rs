//! `qrl compare`: every method on the same test episodes, paired, with its budget; the
//! test seed is one no run used.

mod common;

use std::path::{Path, PathBuf};

use common::qrl;
use qrl_experiments::compare::{self, CompareOptions, Entry};
use qrl_experiments::{ExperimentConfig, run};

fn tmp(name: &str) -> PathBuf {
    common::tmp_dir("compare", name)
}

fn problem(method: &str) -> ExperimentConfig {
    let text = format!(
        "name = \"c\"\nseed = 3\n[env]\npreset = \"single_qubit\"\ndelta = 0.1\n[eval]\ntrajectories = 40\n{method}"
    );
    ExperimentConfig::from_toml_str("test", &text, &[]).unwrap()
}

fn quiet(dir: &Path) -> run::TrainOptions {
    run::TrainOptions {
        verbosity: qrl_experiments::Verbosity::Quiet,
        ..run::TrainOptions::new(dir)
    }
}

fn opts(entries: Vec<Entry>) -> CompareOptions {
    CompareOptions {
        entries,
        test_seed: 99,
        trajectories: 60,
        reference: None,
    }
}

#[test]
fn the_same_policy_in_two_rows_differs_by_exactly_zero_and_a_run_scores_as_qrl_eval_does() {
    let dir = tmp("paired");
    let config = problem("[method]\nkind = \"robust-grape\"\nruns = 3\nmembers = 6\n");
    run::train(&config, &quiet(&dir)).unwrap();
    let method = Entry::parse("robust-grape").unwrap();
    let Entry::Method { label, .. } = &method else {
        panic!("{method:?}")
    };
    let same = Entry::Method {
        label: label.clone(),
        method: config.method.clone(),
    };
    let report = compare::compare(
        &config,
        &opts(vec![
            Entry::DoNothing,
            Entry::Random,
            same,
            Entry::Run(dir.clone()),
        ]),
    )
    .unwrap();
    assert_eq!(report.rows.len(), 4);
    // The run directory and the method trained here hold the same sequence: on the same
    // episodes every difference is 0, so the paired difference is exactly 0.
    let reference = &report.reference;
    let other = report
        .rows
        .iter()
        .find(|r| r.method == "robust-grape" && &r.label != reference)
        .unwrap();
    let p = other.paired.as_ref().unwrap();
    assert_eq!((p.mean, p.se, p.verdict.as_str()), (0.0, 0.0, "level"));
    // Doing nothing on this task is 1/3 whatever the perturbation (the initial state's
    // fidelity to the target), far below the reference: a loss.
    let nothing = &report.rows[0];
    assert!((nothing.mean - 1.0 / 3.0).abs() < 1e-9, "{nothing:?}");
    assert_eq!(nothing.paired.as_ref().unwrap().verdict, "loss");
    assert!(nothing.budget.is_none());
    // Paired against doing nothing instead, robust GRAPE is the win, by the same amount.
    let against = compare::compare(
        &config,
        &CompareOptions {
            reference: Some("do nothing".to_owned()),
            ..opts(vec![Entry::DoNothing, Entry::Run(dir.clone())])
        },
    )
    .unwrap();
    assert_eq!(against.reference, "do nothing");
    let p = against.rows[1].paired.as_ref().unwrap();
    assert_eq!(p.verdict, "win");
    assert!((p.mean + nothing.paired.as_ref().unwrap().mean).abs() < 1e-12);
    let e = compare::compare(
        &config,
        &CompareOptions {
            reference: Some("nobody".to_owned()),
            ..opts(vec![Entry::DoNothing])
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--reference") && e.contains("do nothing"), "{e}");
    // The run's row is what `qrl eval` gives on the test seed.
    let eval = run::evaluate_run(
        &dir,
        None,
        &["eval.seed=99".to_owned(), "eval.trajectories=60".to_owned()],
    )
    .unwrap();
    let row = report.rows.iter().find(|r| r.run_dir.is_some()).unwrap();
    assert_eq!(row.mean, eval.agent.mean);
    assert_eq!(row.worst, eval.agent.min);
    let budget = row.budget.as_ref().unwrap();
    assert!(budget.access.model && budget.model_evaluations > 0);
    assert!(row.other_problem.is_none());
}

#[test]
fn a_test_seed_a_run_used_is_refused_and_another_problem_is_marked() {
    let dir = tmp("seeds");
    let config = problem("[method]\nkind = \"grape\"\nruns = 2\n");
    run::train(&config, &quiet(&dir)).unwrap();
    for (seed, what) in [(3, "run seed"), (config.eval.seed, "eval.seed")] {
        let e = compare::compare(
            &config,
            &CompareOptions {
                test_seed: seed,
                ..opts(vec![Entry::Run(dir.clone())])
            },
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("--test-seed") && e.contains(what), "{e}");
    }
    // Compared at another strength, the run's row says it was trained on another problem.
    let mut weaker = config.clone();
    weaker.env.delta = 0.05;
    let report = compare::compare(&weaker, &opts(vec![Entry::Run(dir.clone())])).unwrap();
    let note = report.rows[0].other_problem.as_deref().unwrap();
    assert!(note.contains("delta"), "{note}");
    assert!(report.markdown().contains('†'));
}

#[test]
fn the_cli_compares_named_references_and_a_td3_run_on_one_table() {
    let dir = tmp("cli");
    let run_dir = dir.join("td3");
    let mut args = vec![
        "train",
        "--preset",
        "single_qubit_quick",
        "--run-dir",
        run_dir.to_str().unwrap(),
        "--quiet",
    ];
    args.extend_from_slice(common::TINY);
    let o = qrl(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = dir.join("report.json");
    let o = qrl(&[
        "compare",
        "--preset",
        "single_qubit_quick",
        "--method",
        "do-nothing",
        "--method",
        "robust-grape",
        "--run",
        run_dir.to_str().unwrap(),
        "--trajectories",
        "30",
        "--output",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("| td3 | td3 |"), "{table}");
    assert!(table.contains("paired against `robust-grape`"), "{table}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 3);
    let td3 = &rows[2];
    assert_eq!(td3["budget"]["training_episodes"], 8);
    assert_eq!(td3["budget"]["access"]["model"], false);
    // Bad names and budgets are refused by name.
    for (args, key) in [
        (vec!["--method", "dqn"], "--method"),
        (vec!["--method", "nope"], "--method"),
        (vec!["--trajectories", "0"], "--trajectories"),
    ] {
        let mut a = vec!["compare", "--preset", "single_qubit_quick"];
        a.extend(args);
        let o = qrl(&a);
        assert_eq!(o.status.code(), Some(1));
        assert!(String::from_utf8_lossy(&o.stderr).contains(key));
    }
}

#[test]
fn runs_over_training_seeds_are_aggregated_with_their_interquartile_mean() {
    let dir = tmp("groups");
    let mut dirs = Vec::new();
    for seed in [1, 2] {
        let mut config = problem("[method]\nkind = \"grape\"\nruns = 1\n");
        config.seed = seed;
        let d = dir.join(format!("g-s{seed}"));
        run::train(&config, &quiet(&d)).unwrap();
        dirs.push(Entry::Run(d));
    }
    let mut entries = vec![Entry::parse("robust-grape").unwrap()];
    entries.extend(dirs);
    let report = compare::compare(&problem(""), &opts(entries)).unwrap();
    assert_eq!(report.groups.len(), 1, "{report:?}");
    let g = &report.groups[0];
    assert_eq!((g.label.as_str(), g.runs.len()), ("g", 2));
    let means: Vec<f64> = report.rows[1..].iter().map(|r| r.mean).collect();
    assert_eq!(g.run_means, means);
    // Of two runs nothing is trimmed: the IQM is their mean, inside its interval.
    assert!((g.iqm - (means[0] + means[1]) / 2.0).abs() < 1e-15);
    assert!(g.iqm_ci[0] <= g.iqm && g.iqm <= g.iqm_ci[1]);
    // Nominal GRAPE at d = 0.1 is far below robust GRAPE on every run: a loss.
    assert_eq!(g.verdict, "loss");
    assert!(report.markdown().contains("runs over training seeds"));
}
