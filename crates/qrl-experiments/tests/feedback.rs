//! `qrl feedback-grape`: a short run on the GHZ problem writes a record whose evaluation
//! went through the environment, and bad inputs name what is wrong.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::qrl;

fn tmp(name: &str) -> PathBuf {
    common::tmp_dir("feedback", name)
}

/// Robust GRAPE's 18-step sequence for the `ghz3` preset, as `qrl baseline` recorded it.
fn robust_grape_record() -> String {
    concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/data/baselines/robust-grape_ghz3.json"
    )
    .to_owned()
}

/// `qrl feedback-grape --preset ghz3 --output OUT`, then `extra`, then [`SHORT`].
fn feedback_grape(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "feedback-grape",
        "--preset",
        "ghz3",
        "--output",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    args.extend_from_slice(SHORT);
    qrl(&args)
}

const SHORT: &[&str] = &[
    "--iterations",
    "60",
    "--batch",
    "32",
    "--validation",
    "40",
    "--set",
    "eval.trajectories=40",
];

#[test]
fn a_short_run_on_ghz3_improves_on_its_sequence_through_the_environment() {
    let dir = tmp("ok");
    let out = dir.join("record.json");
    let schedule = robust_grape_record();
    // A smaller first step than the default: with 60 updates Adam's first steps on all
    // 783 parameters would cost more than the short run gains back.
    let o = feedback_grape(&out, &["--schedule", &schedule, "--learning-rate=1e-3"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(r["kind"], "feedback_grape");
    assert_eq!(r["parameters"], 18 + 5 * 18 * 17 / 2);
    let e = &r["eval"];
    for k in ["feedback", "schedule", "do_nothing", "random"] {
        assert_eq!(e[k]["n"], 40, "{k}");
    }
    // The sequence alone is played as recorded (f32 actions), through the environment.
    let seq: Vec<f64> =
        serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(&schedule).unwrap())
            .unwrap()["controls_of_best"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
    for (a, c) in e["schedule"]["first_actions"]
        .as_array()
        .unwrap()
        .iter()
        .zip(&seq)
    {
        assert!((a.as_f64().unwrap() - c).abs() < 1e-6, "{a} vs {c}");
    }
    // Doing nothing leaves |000>: fidelity 1/2 with GHZ.
    assert!((e["do_nothing"]["mean"].as_f64().unwrap() - 0.5).abs() < 1e-9);
    // Sixty updates already help, on the validation draws and on the environment's.
    let curve = r["curve"].as_array().unwrap();
    let first = curve[0]["value"].as_f64().unwrap();
    let last = curve[curve.len() - 1]["value"].as_f64().unwrap();
    assert!(last > first + 1e-3, "{first} -> {last}");
    assert!(
        e["feedback"]["mean"].as_f64().unwrap() > e["schedule"]["mean"].as_f64().unwrap(),
        "{e}"
    );
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn bad_inputs_name_what_is_wrong() {
    let dir = tmp("bad");
    let out = dir.join("r.json");
    let schedule = robust_grape_record();
    let fails = |extra: &[&str], needle: &str| {
        let o = feedback_grape(&out, extra);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(needle),
            "{extra:?}: {err}"
        );
        o
    };
    fails(
        &["--schedule", &schedule, "--set", "env.steps=9"],
        "--schedule",
    );
    let offset = format!("env.action_offset=[{}]", vec!["0.1"; 18].join(", "));
    fails(
        &["--schedule", &schedule, "--set", &offset],
        "env.action_offset",
    );
    let not_a_record = dir.join("x.json");
    std::fs::write(&not_a_record, "{\"controls\": [1.0]}").unwrap();
    fails(
        &["--schedule", not_a_record.to_str().unwrap()],
        "controls_of_best",
    );
    fails(
        &["--schedule", &schedule, "--learning-rate=-1"],
        "learning_rate",
    );
    // The deprecated spelling still reaches the same check, and says it is deprecated.
    let o = fails(&["--schedule", &schedule, "--lr=-1"], "learning_rate");
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("`--lr` is deprecated"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    fails(
        &["--schedule", &schedule, "--set", "env.t1=100"],
        "needs a closed problem",
    );
    assert!(!out.exists(), "no record is written for a refused run");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn finite_shots_train_the_law_on_their_noise_unless_told_not_to() {
    let dir = tmp("shots");
    let schedule = robust_grape_record();
    let run = |extra: &[&str]| {
        let out = dir.join("r.json");
        let mut args = vec!["--schedule", &schedule, "--set", "env.shots=200"];
        args.extend_from_slice(extra);
        let o = feedback_grape(&out, &args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice::<serde_json::Value>(&std::fs::read(&out).unwrap()).unwrap()
    };
    let noisy = run(&[]);
    let exact = run(&["--exact-training"]);
    assert_eq!(noisy["params"]["shots"], 200);
    assert!(exact["params"]["shots"].is_null());
    // The open-loop start ignores what it reads, so both curves start alike; the
    // gradients, through noisy observations or not, then differ.
    assert_eq!(noisy["curve"][0]["value"], exact["curve"][0]["value"]);
    assert_ne!(noisy["law"], exact["law"]);
    // Both are evaluated on the environment's 200-shot estimates.
    assert!(noisy["eval"]["feedback"]["shots"].as_u64().unwrap() > 0);
    std::fs::remove_dir_all(dir).ok();
}
