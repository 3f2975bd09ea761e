//! The `qrl` binary: a tiny run end to end, and every kind of bad input giving a clear
//! message that names the file or key, a non-zero exit status, and no damage.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::TINY;

fn qrl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_qrl"))
        .args(args)
        .output()
        .expect("the qrl binary runs")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("qrl-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn train_args<'a>(run_dir: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec![
        "train",
        "--preset",
        "single_qubit_quick",
        "--run-dir",
        run_dir,
        "--quiet",
    ];
    v.extend_from_slice(TINY);
    v.extend_from_slice(extra);
    v
}

#[test]
fn train_then_eval_then_report() {
    let dir = tmp("ok");
    let run = dir.join("run");
    let run_s = run.to_str().unwrap();
    let o = qrl(&train_args(run_s, &[]));
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("evaluation over 8 trajectories"), "{out}");

    let stem = dir.join("dtest");
    let o = qrl(&[
        "eval",
        run_s,
        "--delta",
        "0",
        "--delta",
        "0.5",
        "--set",
        "eval.trajectories=4",
        "--json",
        "--plot",
        stem.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let results = v[0]["results"].as_array().unwrap();
    assert_eq!(results.len(), 2);
    assert_eq!(results[1]["agent"]["delta"], 0.5);
    assert_eq!(results[1]["agent"]["n"], 4);
    for f in ["dtest.png", "dtest.svg", "dtest_hist.png", "dtest_hist.svg"] {
        assert!(dir.join(f).exists(), "{f}");
    }
    // Settings that nothing in an evaluation reads are refused by name.
    for set in ["agent.hidden=32", "train.trajectories=5", "seed=3"] {
        let o = qrl(&["eval", run_s, "--set", set]);
        assert_fails_naming(&o, set.split('=').next().unwrap());
    }
    // The run's metric is recorded, and names the axis of the plot.
    assert_eq!(v[0]["metric"], "fidelity");
    let svg = std::fs::read_to_string(dir.join("dtest.svg")).unwrap();
    assert!(svg.contains("mean fidelity"), "the y axis names the metric");

    // The same figure again from the saved evaluation, without the run.
    let saved = dir.join("dtest.json");
    std::fs::write(&saved, &o.stdout).unwrap();
    let again = dir.join("again");
    let o2 = qrl(&[
        "eval",
        "--from",
        saved.to_str().unwrap(),
        "--plot",
        again.to_str().unwrap(),
    ]);
    assert!(o2.status.success(), "{}", stderr(&o2));
    assert!(String::from_utf8_lossy(&o2.stdout).contains("d_test 0.5"));
    assert_eq!(
        std::fs::read_to_string(dir.join("again.svg")).unwrap(),
        svg,
        "the figure from the record is the figure from the run"
    );
    // A file that is not an evaluation is an error naming it; --from excludes runs.
    let o2 = qrl(&["eval", "--from", run.join("config.toml").to_str().unwrap()]);
    assert_fails_naming(&o2, "config.toml");
    let o2 = qrl(&["eval", run_s, "--from", saved.to_str().unwrap()]);
    assert!(!o2.status.success());

    // The critic check replays the policy's own episode: at d = 0 the 1-qubit task has
    // nothing random, so its metric is the evaluation's at d_test = 0 (up to the batched
    // evaluation's rounding: 1e-5 here).
    let o = qrl(&["critic", run_s, "--delta", "0", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let c: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let eval_d0 = results[0]["agent"]["mean"].as_f64().unwrap();
    assert!(
        (c["metric"].as_f64().unwrap() - eval_d0).abs() < 1e-4,
        "{} vs {eval_d0}",
        c["metric"]
    );
    let steps = c["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 20, "one row per step of the 1-qubit task");
    for r in steps {
        for k in ["q1", "q2", "return_to_go", "dq1", "true_closed_loop"] {
            assert!(r[k].as_f64().unwrap().is_finite(), "{k}: {r}");
        }
    }
    // Nothing follows the last step: closed and open loop are the same derivative.
    let last = &steps[19];
    assert_eq!(last["true_closed_loop"], last["true_open_loop"]);
    let o = qrl(&["critic", run_s, "--fd-step", "0"]);
    assert_fails_naming(&o, "--fd-step");
    let o = qrl(&["critic", run_s, "--delta", "0"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("| dQ1/da |"));

    let stem = dir.join("curves");
    let o = qrl(&[
        "report",
        dir.to_str().unwrap(),
        "--plot",
        stem.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("single_qubit_quick"));
    for f in [
        "curves.png",
        "curves.svg",
        "curves_running.png",
        "curves_running.svg",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn baselines_print_table_rows() {
    // GRAPE on the 1-qubit task at d = 0 reaches fidelity 1 (qcontrol's own tests check
    // > 0.999); with 3 runs this takes well under a second.
    let o = qrl(&[
        "baseline",
        "grape",
        "--preset",
        "single_qubit_d0",
        "--runs",
        "3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    let row = out.lines().last().unwrap();
    let mean: f64 = row.split('|').nth(5).unwrap().trim().parse().unwrap();
    assert!(mean > 0.999, "{out}");
    // The clairvoyant ceiling at d = 1 on one qubit: robust GRAPE's open loop cannot hold
    // every perturbation (0.634 over 500 in docs/results.md), but each known perturbed
    // system is controllable again (> 0.99 on every one of these 8).
    let o = qrl(&[
        "baseline",
        "clairvoyant",
        "--preset",
        "single_qubit_d1",
        "--runs",
        "2",
        "--members",
        "4",
        "--eval-samples",
        "8",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["kind"], "clairvoyant");
    let open = v["robust"]["best"].as_f64().unwrap();
    let clair = &v["clairvoyant"];
    assert_eq!(clair["n"], 8);
    assert!(open < 0.95, "robust open loop {open}");
    assert!(clair["min"].as_f64().unwrap() > 0.99, "{clair}");
    // It needs perturbations.
    let o = qrl(&["baseline", "clairvoyant", "--preset", "single_qubit_d0"]);
    assert_fails_naming(&o, "env.delta");
    // TQA needs a QAOA preset: a clear error otherwise.
    let o = qrl(&["baseline", "tqa", "--preset", "single_qubit_d0"]);
    assert_fails_naming(&o, "QAOA");
    let o = qrl(&[
        "baseline", "tqa", "--preset", "qaoa6_d0", "--p", "1", "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["kind"], "tqa");
    assert!(v.get("robust").is_none(), "no robust stage at d = 0");
    // At d > 0 the robust stage starts from the nominal optimum and keeps the best point
    // seen, so its training-ensemble value cannot fall below the start's.
    let o = qrl(&[
        "baseline",
        "tqa",
        "--preset",
        "qaoa6_d0.05",
        "--p",
        "1",
        "--members",
        "4",
        "--eval-samples",
        "20",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let r = &v["robust"][0];
    assert_eq!(r["p"], 1);
    assert_eq!(r["robust"]["n"], 20);
    let start = r["nominal_training_value"].as_f64().unwrap();
    let end = r["optimized"]["value"].as_f64().unwrap();
    assert!(end >= start, "{end} < {start}");
    for k in ["nominal", "robust", "clairvoyant"] {
        let m = r[k]["mean"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&m), "{k}: {m}");
    }
    // The clairvoyant stage re-optimises the robust optimum on each of the same evaluation
    // perturbations, keeping the best point seen: no member can fall below it.
    assert_eq!(r["clairvoyant"]["n"], 20);
    for stat in ["mean", "min"] {
        let clair = r["clairvoyant"][stat].as_f64().unwrap();
        let robust = r["robust"][stat].as_f64().unwrap();
        assert!(clair >= robust - 1e-12, "{stat}: {clair} < {robust}");
    }
}

#[test]
fn help_is_available_for_every_command() {
    for cmd in [
        "train",
        "eval",
        "sweep",
        "baseline",
        "report",
        "critic",
        "presets",
        "show-config",
    ] {
        let o = qrl(&[cmd, "--help"]);
        assert!(o.status.success(), "{cmd}: {}", stderr(&o));
        assert!(
            String::from_utf8_lossy(&o.stdout).contains("Usage"),
            "{cmd}"
        );
    }
}

#[test]
fn deep_rl_baselines_print_rows_and_write_json() {
    // A tiny budget (about a second per method in the dev profile). Doing nothing gives
    // F = 1/3 on this task (|0> against eq. 8's target) and random durations about 0.48
    // (the random row `qrl train` prints for it); both methods must pass 0.9 (they reach
    // 0.99 and 0.97 with these seeds).
    let dir = tmp("deep");
    for (method, episodes) in [("dql", "150"), ("pg", "3000")] {
        let json = dir.join(format!("{method}.json"));
        let o = qrl(&[
            "baseline",
            method,
            "--preset",
            "single_qubit_d0",
            "--runs",
            "2",
            "--episodes",
            episodes,
            "--output",
            json.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let out = String::from_utf8_lossy(&o.stdout);
        let row = out.lines().last().unwrap();
        assert!(
            row.starts_with(&format!("| {method} | single_qubit_d0 | 0 | 2 |")),
            "{out}"
        );
        let mean: f64 = row.split('|').nth(5).unwrap().trim().parse().unwrap();
        assert!(mean > 0.9, "{out}");
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
        assert_eq!(v["kind"], "deep");
        assert_eq!(v["outcomes"].as_array().unwrap().len(), 2);
        assert_eq!(v["duration_set"].as_array().unwrap().len(), 21);
        assert!((v["mean"].as_f64().unwrap() - mean).abs() < 1e-6);
        // Zhang et al.'s score, the best final fidelity of the last training episodes, is
        // reported beside it, per run and as the row's last column.
        for o in v["outcomes"].as_array().unwrap() {
            let f = o["best_recent_fidelity"].as_f64().unwrap();
            assert!(f > 1.0 / 3.0 && f <= 1.0 + 1e-9, "{o}");
        }
        let recent = row.split('|').nth(11).unwrap().trim();
        let recent_mean: f64 = recent.split(' ').next().unwrap().parse().unwrap();
        assert!((v["best_recent_mean"].as_f64().unwrap() - recent_mean).abs() < 1e-6);
    }
    // Bad input: a clear message naming the cause.
    let o = qrl(&["baseline", "dql", "--preset", "qaoa6", "--runs", "1"]);
    assert_fails_naming(&o, "state-transfer");
    let base = [
        "baseline",
        "pg",
        "--preset",
        "single_qubit_d0",
        "--runs",
        "1",
    ];
    fn with<'a>(base: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
        [base, extra].concat()
    }
    assert_fails_naming(&qrl(&with(&base, &["--param", "lr=-1"])), "lr");
    assert_fails_naming(
        &qrl(&with(&base, &["--param", "learning_rate=1"])),
        "learning_rate",
    );
    assert_fails_naming(&qrl(&with(&base, &["--durations", "1"])), "durations");
    assert_fails_naming(&qrl(&with(&base, &["--episodes", "0"])), "episodes");
    assert_fails_naming(&qrl(&with(&base, &["--reward-scale=0"])), "reward_scale");
    let o = qrl(&[
        "baseline",
        "grape",
        "--preset",
        "single_qubit_d0",
        "--episodes",
        "5",
    ]);
    assert_fails_naming(&o, "dql, pg");
    let o = qrl(&[
        "baseline",
        "grape",
        "--preset",
        "single_qubit_d0",
        "--reward-protocol",
        "zhang2019",
    ]);
    assert_fails_naming(&o, "dql, pg");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn assert_fails_naming(o: &Output, needle: &str) {
    assert!(!o.status.success(), "expected failure");
    let e = stderr(o);
    assert!(e.contains(needle), "stderr does not name `{needle}`: {e}");
}

#[test]
fn bad_input_is_reported_clearly() {
    let dir = tmp("bad");
    let d = |p: &str| dir.join(p).to_string_lossy().into_owned();

    // Missing configuration file.
    let o = qrl(&["train", "--config", &d("missing.toml")]);
    assert_fails_naming(&o, "missing.toml");

    // Malformed TOML.
    std::fs::write(dir.join("broken.toml"), "name = [unclosed").unwrap();
    let o = qrl(&["train", "--config", &d("broken.toml")]);
    assert_fails_naming(&o, "broken.toml");

    // A misspelt key, in a file and in --set.
    let o = qrl(&["show-config", "--preset", "qaoa6"]);
    assert!(o.status.success());
    let good = String::from_utf8_lossy(&o.stdout).replace("delta = ", "dleta = ");
    std::fs::write(dir.join("typo.toml"), good).unwrap();
    let o = qrl(&["train", "--config", &d("typo.toml")]);
    assert_fails_naming(&o, "dleta");
    let o = qrl(&["train", "--preset", "qaoa6", "--set", "agent.gama=0.9"]);
    assert_fails_naming(&o, "gama");

    // Out-of-range values.
    let o = qrl(&["train", "--preset", "qaoa6", "--set", "env.delta=-1"]);
    assert_fails_naming(&o, "env.delta");
    let o = qrl(&["train", "--preset", "qaoa6", "--set", "agent.gamma=1.5"]);
    assert_fails_naming(&o, "gamma");
    let o = qrl(&["train", "--preset", "nonexistent"]);
    assert_fails_naming(&o, "nonexistent");

    // Resume from a directory that is not a run.
    let o = qrl(&["train", "--resume", &d("nothing-here")]);
    assert_fails_naming(&o, "nothing-here");

    // Resume with a different configuration: refused, the run directory untouched.
    let run = d("run");
    let mut a = train_args(&run, &["--stop-after", "4", "--no-eval"]);
    let o = qrl(&a);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = std::fs::read(Path::new(&run).join("checkpoint.safetensors")).unwrap();
    a = vec![
        "train",
        "--resume",
        &run,
        "--preset",
        "single_qubit_quick",
        "--set",
        "env.delta=0.7",
    ];
    let o = qrl(&a);
    assert_fails_naming(&o, "different configuration");
    assert_eq!(
        std::fs::read(Path::new(&run).join("checkpoint.safetensors")).unwrap(),
        before
    );

    // `--set` with `--resume` applies to the saved configuration: a change is refused.
    let o = qrl(&["train", "--resume", &run, "--set", "env.delta=0.3"]);
    assert_fails_naming(&o, "different configuration");

    // A corrupt checkpoint is an error naming it, not a panic.
    std::fs::write(Path::new(&run).join("checkpoint.safetensors"), b"garbage").unwrap();
    let o = qrl(&["train", "--resume", &run, "--quiet"]);
    assert_fails_naming(&o, "checkpoint.safetensors");
    assert!(!stderr(&o).contains("panicked"));

    // Output directory that cannot be created (a file is in the way).
    std::fs::write(dir.join("blocker"), b"x").unwrap();
    let o = qrl(&train_args(&format!("{}/sub", d("blocker")), &[]));
    assert_fails_naming(&o, "blocker");
    assert_eq!(std::fs::read(dir.join("blocker")).unwrap(), b"x");

    // A malformed shard.
    std::fs::write(
        dir.join("sweep.toml"),
        "base = \"qaoa6\"\n[grid]\nseed = [1]\n",
    )
    .unwrap();
    let o = qrl(&["sweep", &d("sweep.toml"), "--shard", "2/2", "--dry-run"]);
    assert_fails_naming(&o, "--shard");
    let o = qrl(&["sweep", &d("sweep.toml"), "--shard", "0/2", "--dry-run"]);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Runs `qrl args` with its stdout a pipe whose reader is already gone (`qrl ... | head`
/// after `head` exited): every write to stdout fails with a broken pipe.
fn qrl_with_closed_stdout(args: &[&str]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_qrl"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the qrl binary runs");
    drop(child.stdout.take());
    child.wait_with_output().expect("qrl finishes")
}

#[test]
fn a_closed_stdout_is_silenced_and_the_command_goes_on() {
    // Printing into a closed pipe: no panic, exit 0, and the files still written.
    let dir = tmp("pipe");
    let o = qrl_with_closed_stdout(&["presets"]);
    assert!(o.status.success(), "{:?}: {}", o.status, stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    let json = dir.join("grape.json");
    let o = qrl_with_closed_stdout(&[
        "baseline",
        "grape",
        "--preset",
        "single_qubit_d0",
        "--runs",
        "2",
        "--output",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{:?}: {}", o.status, stderr(&o));
    assert!(
        json.is_file(),
        "--output written after the table was dropped"
    );
    // Progress lines (`--json`: one per epoch) into a closed pipe: the run still trains
    // to the end and writes its run directory.
    let run = dir.join("run");
    let run_s = run.to_str().unwrap();
    let mut args = train_args(run_s, &[]);
    args.retain(|a| *a != "--quiet");
    args.push("--json");
    let o = qrl_with_closed_stdout(&args);
    assert!(o.status.success(), "{:?}: {}", o.status, stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    assert!(run.join("summary.json").is_file());
    assert!(run.join("eval.json").is_file());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The final fidelity `qrl rollout` prints for twenty steps of 0.5 on `single_qubit_d0`.
fn rollout_fidelity(sets: &[&str]) -> Result<f64, String> {
    let actions = vec!["0.5"; 20].join(",");
    let mut args = vec![
        "rollout",
        "--preset",
        "single_qubit_d0",
        "--actions",
        &actions,
    ];
    for s in sets {
        args.extend(["--set", s]);
    }
    let o = qrl(&args);
    if !o.status.success() {
        return Err(stderr(&o));
    }
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    Ok(r["final"]["fidelity"].as_f64().unwrap())
}

#[test]
fn a_mismatch_changes_the_physics_and_bad_keys_are_named() {
    let nominal = rollout_fidelity(&[]).unwrap();
    let detuned = rollout_fidelity(&["env.mismatch.detuning=0.1"]).unwrap();
    // A number and a list of one are the same setting.
    assert_eq!(
        rollout_fidelity(&["env.mismatch.detuning=[0.1]"]).unwrap(),
        detuned
    );
    assert!((detuned - nominal).abs() > 1e-3, "{nominal} vs {detuned}");
    let e = rollout_fidelity(&["env.mismatch.zz=0.1"]).unwrap_err();
    assert!(
        e.contains("env.mismatch.zz") && e.contains("one qubit"),
        "{e}"
    );
    let e = rollout_fidelity(&["env.mismatch.amplitude=[1, 1, 1]"]).unwrap_err();
    assert!(e.contains("env.mismatch.amplitude"), "{e}");
    let e = rollout_fidelity(&["env.mismatch.bogus=1"]).unwrap_err();
    assert!(e.contains("bogus") && e.contains("env.mismatch"), "{e}");
    // The baselines design and score on the stated model: a mismatch is refused by name.
    let o = qrl(&[
        "baseline",
        "grape",
        "--preset",
        "single_qubit_d0",
        "--set",
        "env.mismatch.detuning=0.1",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("env.mismatch"), "{}", stderr(&o));
}

#[test]
fn huge_counts_are_refused_by_name_before_any_work() {
    let huge = "100000000000";
    let max = "9223372036854775807";
    let eval_huge = format!("eval.trajectories={huge}");
    let eval_max = format!("eval.trajectories={max}");
    let select = format!("train.select_trajectories={huge}");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "train",
                "--preset",
                "single_qubit_quick",
                "--set",
                &eval_huge,
            ],
            "eval.trajectories",
        ),
        (
            vec![
                "train",
                "--preset",
                "single_qubit_quick",
                "--set",
                &eval_max,
            ],
            "eval.trajectories",
        ),
        (
            vec!["train", "--preset", "single_qubit_fast", "--set", &select],
            "train.select_trajectories",
        ),
        (
            vec![
                "baseline",
                "robust-grape",
                "--preset",
                "single_qubit_d0.1",
                "--members",
                huge,
            ],
            "GiB",
        ),
        (
            vec![
                "baseline",
                "grape",
                "--preset",
                "single_qubit_d0.1",
                "--eval-samples",
                huge,
            ],
            "GiB",
        ),
        (
            vec![
                "linear-pg",
                "--preset",
                "ghz3_residual27",
                "--pairs",
                huge,
                "--output",
                "unused.json",
            ],
            "pairs",
        ),
        (
            vec![
                "linear-pg",
                "--preset",
                "ghz3_residual27",
                "--validation",
                huge,
                "--output",
                "unused.json",
            ],
            "validation",
        ),
        (
            vec![
                "linear-pg",
                "--preset",
                "ghz3_residual27",
                "--threads",
                "100000",
                "--output",
                "unused.json",
            ],
            "--threads",
        ),
        (
            vec![
                "baseline",
                "dql",
                "--preset",
                "single_qubit_d0",
                "--episodes",
                max,
            ],
            "episodes",
        ),
        (
            vec![
                "baseline",
                "pg",
                "--preset",
                "single_qubit_d0",
                "--durations",
                huge,
            ],
            "durations",
        ),
    ];
    for (args, key) in cases {
        let o = qrl(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        // Refused with a message, not a panic (101) or an abort (134).
        assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(key), "{args:?}: {}", stderr(&o));
    }
    assert!(!Path::new("unused.json").exists());
}

#[test]
fn a_problem_file_of_name_seed_and_env_alone_rolls_out_trains_and_has_baselines() {
    let dir = tmp("problem-file");
    let file = dir.join("ising.toml");
    let write = |controls: &str, observables: &str| {
        std::fs::write(
            &file,
            format!(
                "name = \"ising\"\nseed = 1\n[env]\npreset = \"custom\"\ndelta = 0.0\n\
                 n_qubits = 2\nsteps = 4\ncontrols = [{controls}]\ntarget = \"11\"\n\
                 observables = \"{observables}\"\n"
            ),
        )
        .unwrap();
    };
    write(r#""1 Z1 Z2", "1 X1 + 1 X2""#, "Z1, Z2");
    let f = file.to_str().unwrap();
    let o = qrl(&["rollout", "--config", f, "--actions", "0.1,0.2,0.3,0.4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = qrl(&["baseline", "grape", "--config", f, "--runs", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let run = dir.join("run");
    let mut args = vec![
        "train",
        "--config",
        f,
        "--run-dir",
        run.to_str().unwrap(),
        "--quiet",
    ];
    args.extend_from_slice(TINY);
    let o = qrl(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    // The sections it left out were filled in with their defaults and written down.
    let saved = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(
        saved.contains("[agent]") && saved.contains("[eval]"),
        "{saved}"
    );
    assert!(saved.contains("seed = 424242"), "{saved}");
    // Meaningless problems are refused by name: a control that is zero or the identity, an
    // observable given twice.
    for (controls, observables, needle) in [
        (r#""0 Z1", "1 X1 + 1 X2""#, "Z1, Z2", "control 0 is zero"),
        (
            r#""2 II", "1 X1 + 1 X2""#,
            "Z1, Z2",
            "multiple of the identity",
        ),
        (r#""1 Z1 Z2", "1 X1 + 1 X2""#, "Z1, ZI", "same Pauli string"),
    ] {
        write(controls, observables);
        let o = qrl(&["rollout", "--config", f, "--actions", "0.1,0.2,0.3,0.4"]);
        assert!(!o.status.success());
        assert!(stderr(&o).contains(needle), "{needle}: {}", stderr(&o));
    }
}

#[test]
fn upgrade_refuses_what_is_not_a_run_directory() {
    let dir = tmp("upgrade-refuses");
    for path in [dir.join("missing"), dir.clone()] {
        let o = qrl(&["upgrade", path.to_str().unwrap()]);
        assert!(!o.status.success(), "{}", path.display());
        assert!(stderr(&o).contains("not a run directory"), "{}", stderr(&o));
    }
}

#[test]
fn a_rollout_on_quantum_trajectories_agrees_with_the_density_matrix() {
    // One qubit at T1 = 20, T2 = 10: the mean of 4 000 trajectories against the exact
    // density matrix; the fidelity's standard error is at most 0.5 / sqrt(4000) = 0.008, so
    // 0.03 is over 3.5 standard errors.
    let final_of = |method: &str| {
        let actions = vec!["0.5"; 20].join(",");
        let method = format!("env.open_method={method}");
        let o = qrl(&[
            "rollout",
            "--preset",
            "single_qubit_d0.1",
            "--set",
            "env.t1=20",
            "--set",
            "env.t2=10",
            "--set",
            &method,
            "--set",
            "env.quantum_trajectories=4000",
            "--actions",
            &actions,
            "--seed",
            "3",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        (
            r["final"]["fidelity"].as_f64().unwrap(),
            r["final"]["purity"].as_f64().unwrap(),
            r["final"]["standard_errors"]["fidelity"].as_f64(),
        )
    };
    let (fd, pd, exact_se) = final_of("density");
    let (ft, pt, se) = final_of("trajectories");
    assert_eq!(exact_se, None, "an exact fidelity has no standard error");
    let se = se.expect("the trajectories' mean comes with its standard error");
    assert!(se > 0.0 && se < 0.008, "{se}");
    assert!((fd - ft).abs() < 4.5 * se, "fidelity {ft} ± {se} vs {fd}");
    assert!((pd - pt).abs() < 0.03, "purity {pt} vs {pd}");
    assert!(pd < 0.9, "decoherence matters here: purity {pd}");
}

#[test]
fn eval_metric_names_a_plot_label_and_nothing_else() {
    let dir = tmp("metric");
    let saved = dir.join("saved.json");
    std::fs::write(&saved, "[]").unwrap();
    let saved = saved.to_str().unwrap();
    let stem = dir.join("fig");
    let stem = stem.to_str().unwrap();
    // A label that is no metric, and a label without a plot to put it on, are refused.
    let o = qrl(&["eval", "--from", saved, "--metric", "bogus", "--plot", stem]);
    assert_fails_naming(&o, "approximation ratio");
    let o = qrl(&["eval", "--from", saved, "--metric", "fidelity"]);
    assert_fails_naming(&o, "--plot");
    let o = qrl(&[
        "eval", "--from", saved, "--metric", "fidelity", "--plot", stem,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn lstm_td3_learns_the_one_qubit_task_beyond_doing_nothing_and_random() {
    // The one-qubit fast preset with 800 training trajectories (about 25 s in the dev
    // profile on one thread), no policy selection, 200 evaluation episodes: doing nothing
    // gives F = 1/3, random durations 0.49. Seeds 1-4 reached 0.838, 0.894, 0.717 and
    // 0.813 on a 2-core AMD EPYC with AVX-512, so a margin of 0.2 over random holds for
    // each (training is chaotic across CPUs, hence the margin); the test keeps seed 1.
    let dir = tmp("learns");
    let run = dir.join("run");
    let o = qrl(&[
        "train",
        "--preset",
        "single_qubit_fast",
        "--set",
        "seed=1",
        "--set",
        "train.trajectories=800",
        "--set",
        "train.select_every=0",
        "--set",
        "eval.trajectories=200",
        "--set",
        "agent.threads=1",
        "--run-dir",
        run.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("eval.json")).unwrap()).unwrap();
    let mean = |k: &str| e[k]["mean"].as_f64().unwrap();
    assert!((mean("do_nothing") - 1.0 / 3.0).abs() < 1e-6, "{e}");
    assert!(mean("agent") > mean("random") + 0.2, "{e}");
    std::fs::remove_dir_all(dir).ok();
}
