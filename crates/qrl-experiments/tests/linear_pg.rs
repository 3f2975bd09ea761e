//! `qrl linear-pg`: a short run on the GHZ problem writes a complete record, the numbers do
//! not depend on the thread count, and bad inputs name what is wrong.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::qrl;

fn tmp(name: &str) -> PathBuf {
    common::tmp_dir("linear-pg", name)
}

/// The 18-step residual GHZ configuration of the results (corrections in [-0.3, 0.3] to
/// robust GRAPE's sequence), as its run directory recorded it.
fn residual_config() -> String {
    concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/data/ghz3/residual-s1/config.toml"
    )
    .to_owned()
}

/// A robust GRAPE record of `qrl baseline` for the `ghz3` preset (`steps27`: its 27-step
/// variant).
fn robust_grape_record(steps27: bool) -> String {
    format!(
        "{}/../../docs/data/baselines/robust-grape_ghz3{}.json",
        env!("CARGO_MANIFEST_DIR"),
        if steps27 { "_steps27" } else { "" }
    )
}

/// `qrl linear-pg --config RESIDUAL --output OUT` with a small budget, then `extra`.
fn linear_pg(out: &Path, extra: &[&str]) -> Output {
    let config = residual_config();
    linear_pg_on(&["--config", &config], out, extra)
}

/// `qrl linear-pg PROBLEM --output OUT` with a small budget, then `extra`.
fn linear_pg_on(problem: &[&str], out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["linear-pg"];
    args.extend_from_slice(problem);
    args.extend_from_slice(&[
        "--output",
        out.to_str().unwrap(),
        "--iterations",
        "30",
        "--pairs",
        "12",
        "--validation",
        "20",
        "--validate-every",
        "10",
        "--set",
        "eval.trajectories=40",
    ]);
    args.extend_from_slice(extra);
    qrl(&args)
}

fn record_of(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn a_short_run_writes_its_record_and_threads_do_not_change_it() {
    let dir = tmp("ok");
    let (one, two) = (dir.join("one.json"), dir.join("two.json"));
    for (out, threads) in [(&one, "1"), (&two, "2")] {
        let o = linear_pg(out, &["--threads", threads]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // Progress goes to stderr, one line per validation.
        assert_eq!(
            String::from_utf8_lossy(&o.stderr).matches("update").count(),
            4
        );
    }
    let mut r = record_of(&one);
    assert_eq!(r["kind"], "linear_pg");
    assert_eq!(r["residual"], true);
    // sum_{t < 18} (1 + 5 (t + 1)) weights; 2 episodes per pair.
    assert_eq!(r["parameters"], 18 + 5 * 18 * 19 / 2);
    assert_eq!(r["trajectories"], 30 * 2 * 12);
    assert_eq!(r["shots_used"], 0);
    let curve = r["curve"].as_array().unwrap();
    assert_eq!(curve.len(), 4);
    assert_eq!(curve[3]["trajectories"], 720);
    for k in ["agent", "do_nothing", "random"] {
        assert_eq!(r["eval"][k]["n"], 40, "{k}");
    }
    // Doing nothing is robust GRAPE's sequence alone: about 0.98, far above random.
    let nothing = r["eval"]["do_nothing"]["mean"].as_f64().unwrap();
    assert!(nothing > 0.95, "{nothing}");
    assert!(r["eval"]["random"]["mean"].as_f64().unwrap() < nothing);
    let mut r2 = record_of(&two);
    r["train_wall_s"] = 0.into();
    r2["train_wall_s"] = 0.into();
    assert_eq!(r, r2);
}

#[test]
fn a_schedule_from_a_record_becomes_the_sequence_the_law_corrects() {
    let dir = tmp("schedule");
    let out = dir.join("r.json");
    let record = robust_grape_record(false);
    let o = linear_pg_on(&["--preset", "ghz3"], &out, &["--schedule", &record]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = record_of(&out);
    assert_eq!(r["residual"], true);
    // Doing nothing now plays robust GRAPE's sequence (0.98 on these episodes), not the
    // zero durations of the preset (0.5).
    let nothing = r["eval"]["do_nothing"]["mean"].as_f64().unwrap();
    assert!(nothing > 0.95, "{nothing}");
    // A sequence of another length is refused by name.
    let long = robust_grape_record(true);
    let o = linear_pg_on(&["--preset", "ghz3"], &out, &["--schedule", &long]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--schedule") && err.contains("18 steps"),
        "{err}"
    );
}

#[test]
fn bad_settings_are_named() {
    let dir = tmp("bad");
    let out = dir.join("r.json");
    for (extra, field) in [
        (&["--pairs", "0"][..], "pairs"),
        (&["--sigma=-1"][..], "sigma"),
        (&["--threads", "0"][..], "--threads"),
        (
            &["--set", "device.command=\"python3 device.py\""][..],
            "device.command",
        ),
    ] {
        let o = linear_pg(&out, extra);
        assert!(!o.status.success(), "{extra:?} was accepted");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(field), "{extra:?}: {err}");
    }
    assert!(!out.exists());
}

#[test]
fn the_residual_preset_corrects_the_recorded_27_step_sequence() {
    let config = qrl_experiments::presets::load("ghz3_residual27", &[]).unwrap();
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(robust_grape_record(true)).unwrap()).unwrap();
    let recorded: Vec<f64> = record["controls_of_best"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(config.env.action_offset.as_deref(), Some(&recorded[..]));
    assert_eq!(config.env.steps, Some(27));
}

#[test]
fn it_trains_on_an_open_system_where_feedback_grape_refuses() {
    // Model-free, it needs nothing of the dynamics: T1/T2 Lindblad steps run behind the
    // same environment, its updates happen (episodes counted, the validation curve
    // written, the law moved off the sequence), and decoherence costs the sequence alone
    // fidelity on these episodes. Feedback GRAPE, whose gradient is written for closed
    // dynamics, refuses the same problem by name.
    let dir = tmp("open");
    let config = residual_config();
    let run = |extra: &[&str]| {
        let out = dir.join("r.json");
        let mut args = vec![
            "linear-pg",
            "--config",
            &config,
            "--output",
            out.to_str().unwrap(),
            "--iterations",
            "2",
            "--pairs",
            "4",
            "--validation",
            "4",
            "--set",
            "eval.trajectories=12",
        ];
        args.extend_from_slice(extra);
        let o = qrl(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        record_of(&out)
    };
    let open_set = ["--set", "env.t1=20", "--set", "env.t2=10"];
    let closed = run(&[]);
    let open = run(&open_set);
    assert_eq!(open["trajectories"], 2 * 4 * 2);
    assert_eq!(open["curve"].as_array().unwrap().len(), 2);
    let weights = |r: &serde_json::Value| r["policy"].to_string();
    assert_ne!(
        weights(&open),
        weights(&closed),
        "the open run's law is the closed run's"
    );
    let nothing = |r: &serde_json::Value| r["eval"]["do_nothing"]["mean"].as_f64().unwrap();
    assert!(
        nothing(&open) < nothing(&closed) - 0.05,
        "open {}, closed {}",
        nothing(&open),
        nothing(&closed)
    );
    let schedule = robust_grape_record(false);
    let unused = dir.join("feedback.json");
    let mut args = vec![
        "feedback-grape",
        "--preset",
        "ghz3",
        "--schedule",
        &schedule,
        "--output",
        unused.to_str().unwrap(),
    ];
    args.extend_from_slice(&open_set);
    let o = qrl(&args);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("needs a closed problem"),
        "{e}"
    );
    assert!(!unused.exists());
}

#[test]
fn it_learns_ghz_from_scratch_beyond_doing_nothing_and_random() {
    // 27 steps from all-zero durations (doing nothing stays at |000>: F = 0.5; random
    // durations in [-2, 2] 0.12), rewarded by the GHZ stabiliser witness alone: 500 updates
    // of 64 pairs (64 000 episodes, about 5 s in the dev profile). Seeds 1, 2, 3 reached
    // 0.595, 0.775 and 0.616 on these 200 evaluation episodes, so the margin of 0.05 over
    // doing nothing holds for each; the test keeps seed 1.
    let dir = tmp("learns");
    let out = dir.join("r.json");
    let o = qrl(&[
        "linear-pg",
        "--preset",
        "ghz3",
        "--set",
        "env.steps=27",
        "--set",
        "agent.history_len=27",
        "--set",
        "env.action_low=-2",
        "--set",
        "env.action_high=2",
        "--set",
        "env.cost=\"-1 Z1 Z2 - 1 Z2 Z3 - 1 X1 X2 X3\"",
        "--sigma",
        "0.1",
        "--iterations",
        "500",
        "--pairs",
        "64",
        "--validation",
        "50",
        "--validate-every",
        "100",
        "--set",
        "eval.trajectories=200",
        "--output",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let e = &record_of(&out)["eval"];
    let mean = |k: &str| e[k]["mean"].as_f64().unwrap();
    assert!((mean("do_nothing") - 0.5).abs() < 1e-9, "{e}");
    assert!(mean("agent") > mean("do_nothing") + 0.05, "{e}");
    assert!(mean("agent") > mean("random") + 0.3, "{e}");
    std::fs::remove_dir_all(dir).ok();
}
