//! Methods as data: every `[method]` kind trains from a TOML file into the same run
//! directory, agrees with the subcommand it replaces, chooses without the evaluation's
//! draws, and reloads for `qrl eval`.

mod common;

use std::path::{Path, PathBuf};

use common::qrl;
use qrl_experiments::{ExperimentConfig, method, run};

fn tmp(name: &str) -> PathBuf {
    common::tmp_dir("methods", name)
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A problem file of `name`, `seed` and `[env]`, with a `[method]` table and `eval`
/// trajectories.
fn problem(env: &str, method: &str, eval: usize) -> String {
    format!(
        "name = \"m\"\nseed = 3\n\n[env]\n{env}\n\n[eval]\ntrajectories = {eval}\n\n[method]\n{method}\n"
    )
}

const ONE_QUBIT: &str = "preset = \"single_qubit\"\ndelta = 0.1";

fn parse(text: &str) -> ExperimentConfig {
    ExperimentConfig::from_toml_str("test", text, &[]).unwrap()
}

fn quiet(dir: &Path) -> run::TrainOptions {
    run::TrainOptions {
        verbosity: qrl_experiments::Verbosity::Quiet,
        ..run::TrainOptions::new(dir)
    }
}

#[test]
fn robust_grape_keeps_the_restart_it_optimised_best_and_never_sees_the_test_draws() {
    let dir = tmp("robust");
    let text = problem(
        ONE_QUBIT,
        "kind = \"robust-grape\"\nruns = 4\nmembers = 8",
        200,
    );
    let config = parse(&text);
    let out = run::train(&config, &quiet(&dir.join("a"))).unwrap();
    let a = dir.join("a");
    for f in [
        "config.toml",
        "policy.json",
        "train.json",
        "eval.json",
        "summary.json",
    ] {
        assert!(a.join(f).exists(), "{f}");
    }
    let record = json(&a.join("train.json"));
    let values: Vec<f64> = record["train_values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let best = record["best_run"].as_u64().unwrap() as usize;
    assert!(values.iter().all(|v| *v <= values[best]), "{values:?}");
    let budget = out.budget.as_ref().unwrap();
    assert_eq!(budget.method, "robust-grape");
    assert!(budget.access.model && !budget.access.privileged_selection);
    assert_eq!(budget.training_episodes, 0);
    assert!(budget.model_evaluations >= 4 * 8);
    // Another evaluation seed: the same sequence (the choice read no evaluation draw), a
    // different score.
    let mut other = config.clone();
    other.eval.seed = 777;
    run::train(&other, &quiet(&dir.join("b"))).unwrap();
    assert_eq!(
        json(&a.join("policy.json")),
        json(&dir.join("b").join("policy.json"))
    );
    let e = out.eval.unwrap();
    assert_ne!(
        e.agent.mean,
        json(&dir.join("b/eval.json"))["agent"]["mean"]
    );
    // A robust sequence at d = 0.1 is far above doing nothing (1/3 on this task) and
    // random durations.
    assert!(e.agent.mean > 0.99 && e.do_nothing.mean < 0.34, "{e:?}");
    assert!(e.agent.mean > e.random.mean + 0.4);
}

#[test]
fn grape_at_d0_scores_through_the_environment_what_the_model_says() {
    // The environment (qenv) and the model (qcontrol) are separate implementations of
    // the same problem: the sequence's fidelity through the environment must be the
    // figure GRAPE optimised.
    let dir = tmp("grape");
    let env = "preset = \"two_qubit\"\ndelta = 0.0";
    let config = parse(&problem(env, "kind = \"grape\"\nruns = 2", 3));
    let out = run::train(&config, &quiet(&dir)).unwrap();
    let record = json(&dir.join("train.json"));
    let best = record["best_run"].as_u64().unwrap() as usize;
    let value = record["train_values"][best].as_f64().unwrap();
    let mean = out.eval.unwrap().agent.mean;
    assert!((mean - value).abs() < 1e-9, "{mean} vs {value}");
    assert!(value > 0.999, "{value}");
}

#[test]
fn linear_pg_as_data_gives_the_subcommand_s_law_and_numbers() {
    let dir = tmp("lpg");
    let config_path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/data/ghz3/residual-s1/config.toml"
    );
    let settings = [
        ("iterations", "30"),
        ("pairs", "12"),
        ("validation", "20"),
        ("validate_every", "10"),
    ];
    let record = dir.join("record.json");
    let mut args = vec![
        "linear-pg",
        "--config",
        config_path,
        "--seed",
        "1",
        "--output",
        record.to_str().unwrap(),
        "--set",
        "eval.trajectories=40",
    ];
    let flags: Vec<String> = settings
        .iter()
        .map(|(k, _)| format!("--{}", k.replace('_', "-")))
        .collect();
    for ((_, v), f) in settings.iter().zip(&flags) {
        args.extend([f.as_str(), v]);
    }
    let o = qrl(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    // The same problem and settings as a [method] table: the saved configuration's TD3
    // tables replaced by it.
    let mut table: toml::Table =
        toml::from_str(&std::fs::read_to_string(config_path).unwrap()).unwrap();
    table.remove("agent");
    table.remove("train");
    let mut m = toml::Table::new();
    m.insert("kind".into(), "linear-pg".into());
    for (k, v) in settings {
        m.insert(k.into(), v.parse::<i64>().unwrap().into());
    }
    table.insert("method".into(), m.into());
    let run_dir = dir.join("run");
    let file = dir.join("method.toml");
    std::fs::write(&file, toml::to_string(&table).unwrap()).unwrap();
    let o = qrl(&[
        "train",
        "--config",
        file.to_str().unwrap(),
        "--run-dir",
        run_dir.to_str().unwrap(),
        "--set",
        "eval.trajectories=40",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let old = json(&record);
    let law = json(&run_dir.join("policy.json"));
    assert_eq!(law["kind"], "linear-pg");
    assert_eq!(law["law"], old["policy"]);
    let eval = json(&run_dir.join("eval.json"));
    for k in ["agent", "do_nothing", "random"] {
        assert_eq!(eval[k]["mean"], old["eval"][k]["mean"], "{k}");
    }
    let summary = json(&run_dir.join("summary.json"));
    assert_eq!(summary["budget"]["training_episodes"], old["trajectories"]);
    assert_eq!(summary["budget"]["validation_episodes"], 4 * 20);
    assert_eq!(summary["budget"]["access"]["replayed_draws"], true);
    // `qrl eval` reloads the law and scores it on the same draws.
    let o = qrl(&["eval", run_dir.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let again: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let first = &again[0]["results"][0]["agent"]["mean"];
    assert_eq!(first, &eval["agent"]["mean"], "{again}");
}

#[test]
fn feedback_grape_as_data_gives_the_subcommand_s_law() {
    let dir = tmp("feedback");
    let schedule = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/data/baselines/robust-grape_single_qubit_d0.1.json"
    );
    let record = dir.join("record.json");
    let o = qrl(&[
        "feedback-grape",
        "--preset",
        "single_qubit_d0.1",
        "--schedule",
        schedule,
        "--iterations",
        "40",
        "--batch",
        "16",
        "--validation",
        "30",
        "--seed",
        "5",
        "--output",
        record.to_str().unwrap(),
        "--set",
        "eval.trajectories=30",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = format!(
        "base = \"single_qubit_d0.1\"\nseed = 5\n[eval]\ntrajectories = 30\n[method]\nkind = \"feedback-grape\"\nschedule = {schedule:?}\niterations = 40\nbatch = 16\nvalidation = 30\n"
    );
    let config = parse(&text);
    let run_dir = dir.join("run");
    let out = run::train(&config, &quiet(&run_dir)).unwrap();
    let old = json(&record);
    let law = json(&run_dir.join("policy.json"));
    assert_eq!(law["law"], old["law"]);
    assert_eq!(
        serde_json::to_value(out.eval.unwrap().agent.mean).unwrap(),
        old["eval"]["feedback"]["mean"]
    );
    let budget = out.budget.unwrap();
    assert_eq!(budget.model_evaluations, 40 * 16);
    assert!(budget.access.model);
}

#[test]
fn feedback_grape_without_a_schedule_corrects_robust_grape_s_and_counts_it() {
    let dir = tmp("feedback-own");
    let method = "kind = \"feedback-grape\"\niterations = 20\nbatch = 8\nvalidation = 10\n[method.robust_grape]\nruns = 2\nmembers = 4";
    let out = run::train(&parse(&problem(ONE_QUBIT, method, 20)), &quiet(&dir)).unwrap();
    let record = json(&dir.join("train.json"));
    let rg = &record["robust_grape"];
    assert_eq!(record["schedule"], rg["controls"]);
    let rg_evals = rg["model_evaluations"].as_u64().unwrap();
    assert_eq!(out.budget.unwrap().model_evaluations, rg_evals + 20 * 8);
}

#[test]
fn a_resumed_one_shot_run_trains_again_to_the_same_numbers() {
    let dir = tmp("resume");
    let config = parse(&problem(ONE_QUBIT, "kind = \"grape\"\nruns = 3", 10));
    let first = run::train(&config, &quiet(&dir)).unwrap();
    let policy = std::fs::read(dir.join("policy.json")).unwrap();
    // A second run into the same directory is refused; a resume runs again.
    let e = run::train(&config, &quiet(&dir)).unwrap_err().to_string();
    assert!(e.contains("already holds a run"), "{e}");
    let again = run::train(
        &config,
        &run::TrainOptions {
            resume: true,
            ..quiet(&dir)
        },
    )
    .unwrap();
    assert_eq!(std::fs::read(dir.join("policy.json")).unwrap(), policy);
    assert_eq!(first.eval, again.eval);
    // A changed configuration is refused by name.
    let mut other = config.clone();
    other.method = method::MethodSection::Grape(method::GrapeMethod {
        runs: 4,
        ..Default::default()
    });
    let e = run::train(
        &other,
        &run::TrainOptions {
            resume: true,
            ..quiet(&dir)
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("runs"), "{e}");
}

#[test]
fn method_tables_refuse_what_they_would_not_read() {
    let base = problem(ONE_QUBIT, "kind = \"robust-grape\"", 10);
    let bad = |text: &str, overrides: &[&str], needle: &str| {
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        let e = ExperimentConfig::from_toml_str("t", text, &o)
            .unwrap_err()
            .to_string();
        assert!(e.contains(needle), "{text} {overrides:?}: {e}");
    };
    bad(&base, &["method.foo=1"], "unknown field `foo`");
    bad(&base, &["method.seed=4"], "method.seed");
    bad(&base, &["method.delta=0.2"], "env.delta");
    bad(&base, &["method.kind=dqn"], "qrl baseline dql");
    bad(&base, &["method.kind=reinforce"], "qrl baseline pg");
    let with_runs = problem(ONE_QUBIT, "kind = \"robust-grape\"\nruns = 4", 10);
    bad(&with_runs, &["method.kind=td3"], "no fields");
    bad(&base, &["agent.actor_lr=1e-3"], "[agent]");
    bad(
        &format!("{base}\n[train]\ntrajectories = 4\n"),
        &[],
        "[train]",
    );
    bad(&base, &["method.runs=0"], "method.runs");
    bad(&base, &["method.members=0"], "method.members");
    let lpg = problem(ONE_QUBIT, "kind = \"linear-pg\"", 10);
    bad(&lpg, &["method.pairs=0"], "pairs");
    let fg = problem(ONE_QUBIT, "kind = \"feedback-grape\"", 10);
    bad(&fg, &["method.schedule=[0.1, nan]"], "method.schedule");
    // A base preset's TD3 tables are its TD3 tuning: dropped, not refused, for another
    // method, and left out of the written configuration.
    let config = parse("base = \"single_qubit_fast\"\n[method]\nkind = \"grape\"\n");
    let text = config.to_toml_string().unwrap();
    assert!(
        !text.contains("[agent]") && !text.contains("[train]"),
        "{text}"
    );
    assert_eq!(parse(&text), config);
    // So are a shipped preset's: a preset with another method is the problem alone.
    let preset = qrl_experiments::presets::load(
        "single_qubit_d0.1",
        &[
            "method.kind=robust-grape".to_owned(),
            "method.runs=2".to_owned(),
        ],
    )
    .unwrap();
    assert_eq!(preset.method.kind(), "robust-grape");
    let e = qrl_experiments::presets::load(
        "single_qubit_d0.1",
        &[
            "method.kind=grape".to_owned(),
            "train.trajectories=5".to_owned(),
        ],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("[train]"), "{e}");
    // TD3 stays the default and is written as before (no [method] table).
    let td3 = parse("base = \"single_qubit_fast\"\n");
    assert!(td3.method.is_td3());
    assert!(!td3.to_toml_string().unwrap().contains("[method]"));
}

#[test]
fn linear_pg_refuses_a_device_for_training() {
    let text = problem(ONE_QUBIT, "kind = \"linear-pg\"", 10);
    let config = ExperimentConfig::from_toml_str(
        "t",
        &text,
        &["device.command=\"python3 device.py\"".to_owned()],
    )
    .unwrap();
    let dir = tmp("device");
    let e = run::train(&config, &quiet(&dir)).unwrap_err().to_string();
    assert!(e.contains("device.command"), "{e}");
    assert!(!dir.join("config.toml").exists());
}

#[test]
fn a_calibrated_design_knows_the_mismatch_and_says_so() {
    // At d = 0 with a fixed detuning, GRAPE on the calibrated model reaches through the
    // mismatched environment the figure it optimised; on the stated model it loses what
    // the detuning costs.
    let env = "preset = \"single_qubit\"\ndelta = 0.0\n[env.mismatch]\ndetuning = [0.3]";
    let dir = tmp("calibrated");
    let mut outs = Vec::new();
    for model in ["stated", "calibrated"] {
        let method = format!("kind = \"grape\"\nruns = 3\nmodel = \"{model}\"");
        let d = dir.join(model);
        let out = run::train(&parse(&problem(env, &method, 2)), &quiet(&d)).unwrap();
        let record = json(&d.join("train.json"));
        let best = record["best_run"].as_u64().unwrap() as usize;
        let value = record["train_values"][best].as_f64().unwrap();
        outs.push((out, value));
    }
    let (stated, stated_value) = &outs[0];
    let (calibrated, calibrated_value) = &outs[1];
    let mean = |o: &run::TrainOutcome| o.eval.as_ref().unwrap().agent.mean;
    assert!((mean(calibrated) - calibrated_value).abs() < 1e-9);
    assert!(*calibrated_value > 0.999 && *stated_value > 0.999);
    assert!(
        mean(stated) < mean(calibrated) - 0.01,
        "{} {}",
        mean(stated),
        mean(calibrated)
    );
    assert!(calibrated.budget.as_ref().unwrap().access.mismatch);
    assert!(!stated.budget.as_ref().unwrap().access.mismatch);
}

#[test]
fn feedback_grape_corrects_the_sequence_of_an_open_loop_run_directory() {
    let dir = tmp("feedback-dir");
    let rg = dir.join("rg");
    run::train(
        &parse(&problem(
            ONE_QUBIT,
            "kind = \"robust-grape\"\nruns = 2\nmembers = 4",
            5,
        )),
        &quiet(&rg),
    )
    .unwrap();
    let method = format!(
        "kind = \"feedback-grape\"\nschedule = {:?}\niterations = 5\nbatch = 4\nvalidation = 4",
        rg.display().to_string()
    );
    let fb = dir.join("fb");
    run::train(&parse(&problem(ONE_QUBIT, &method, 5)), &quiet(&fb)).unwrap();
    assert_eq!(
        json(&fb.join("train.json"))["schedule"],
        json(&rg.join("policy.json"))["durations"]
    );
    // A feedback law's directory is no sequence: refused by name.
    let again = format!(
        "kind = \"feedback-grape\"\nschedule = {:?}",
        fb.display().to_string()
    );
    let e = run::train(
        &parse(&problem(ONE_QUBIT, &again, 5)),
        &quiet(&dir.join("x")),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("method.schedule") && e.contains("feedback law"),
        "{e}"
    );
}

#[test]
fn tqa_and_robust_tqa_are_methods_too() {
    // On a 4-qubit QAOA at d = 0 the environment scores TQA's optimum at the figure qcontrol
    // optimised; robust TQA starts there and keeps at least doing nothing's ratio.
    let env = "preset = \"qaoa\"\nn_qubits = 4\np = 3\ndelta = 0.0";
    let dir = tmp("tqa");
    let out = run::train(
        &parse(&problem(env, "kind = \"tqa\"", 3)),
        &quiet(&dir.join("t")),
    )
    .unwrap();
    let record = json(&dir.join("t/train.json"));
    let value = record["train_values"][0].as_f64().unwrap();
    let e = out.eval.unwrap();
    assert!(
        (e.agent.mean - value).abs() < 1e-9,
        "{} vs {value}",
        e.agent.mean
    );
    assert!(e.agent.mean > e.do_nothing.mean + 0.1, "{e:?}");
    let robust = "preset = \"qaoa\"\nn_qubits = 4\np = 3\ndelta = 0.05";
    let out = run::train(
        &parse(&problem(robust, "kind = \"robust-tqa\"\nmembers = 4", 20)),
        &quiet(&dir.join("r")),
    )
    .unwrap();
    assert_eq!(out.budget.unwrap().method, "robust-tqa");
    let e = out.eval.unwrap();
    assert!(e.agent.mean > e.do_nothing.mean, "{e:?}");
    // `runs` is robust GRAPE's, not robust TQA's: refused by name.
    let e = ExperimentConfig::from_toml_str(
        "t",
        &problem(robust, "kind = \"robust-tqa\"\nruns = 3", 5),
        &[],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("unknown field `runs`"), "{e}");
}

#[test]
fn qrl_report_tabulates_one_shot_runs_and_plots_the_curves_of_those_that_have_them() {
    let dir = tmp("report");
    let grape = dir.join("grape");
    run::train(
        &parse(&problem(ONE_QUBIT, "kind = \"grape\"\nruns = 1", 4)),
        &quiet(&grape),
    )
    .unwrap();
    let td3 = dir.join("td3");
    let mut args = vec![
        "train",
        "--preset",
        "single_qubit_quick",
        "--run-dir",
        td3.to_str().unwrap(),
        "--quiet",
    ];
    args.extend_from_slice(common::TINY);
    let o = qrl(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let stem = dir.join("curves");
    let o = qrl(&[
        "report",
        grape.to_str().unwrap(),
        td3.to_str().unwrap(),
        "--plot",
        stem.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        table
            .lines()
            .filter(|l| l.starts_with("| m ") || l.starts_with("| single_qubit_quick "))
            .count(),
        2,
        "{table}"
    );
    assert!(dir.join("curves.svg").exists());
}
