//! `qrl` with a device behind the environment (`--device`): training, evaluation and
//! rollouts on the Qiskit Aer reference device, and a device that dies mid-run.
//!
//! The tests that run the device need `python3` with `devices/qiskit_aer/requirements.txt`,
//! so a plain `cargo test` ignores them; `.ci/run` installs the packages and runs them with
//! `cargo test -- --ignored`, where a missing package fails the test.

use std::path::PathBuf;
use std::process::{Command, Output};

mod common;
use common::TINY;

/// Fails with the install command when python3 cannot import the device's packages.
fn require_aer() {
    let ok = Command::new("python3")
        .args(["-c", "import qiskit, qiskit_aer, scipy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    assert!(
        ok,
        "python3 cannot import qiskit, qiskit_aer and scipy: \
         pip install -r devices/qiskit_aer/requirements.txt"
    );
}

fn device(flags: &str) -> String {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../devices/qiskit_aer/device.py"
    );
    format!("python3 {script} {flags}")
}

fn qrl(args: &[&str], exit_after: Option<usize>) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_qrl"));
    cmd.args(args).env_remove("SLURM_ARRAY_TASK_ID");
    match exit_after {
        Some(n) => cmd.env("AER_DEVICE_EXIT_AFTER", n.to_string()),
        None => cmd.env_remove("AER_DEVICE_EXIT_AFTER"),
    };
    cmd.output().expect("the qrl binary runs")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("qrl-dev-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn train_args<'a>(run_dir: &'a str, device: &'a str) -> Vec<&'a str> {
    let mut v = vec![
        "train",
        "--preset",
        "single_qubit_quick",
        "--run-dir",
        run_dir,
        "--quiet",
        "--device",
        device,
    ];
    v.extend_from_slice(TINY);
    v
}

#[test]
#[ignore = "needs python3 with devices/qiskit_aer/requirements.txt; .ci/run runs it"]
fn a_run_on_a_device_that_dies_resumes_to_the_uninterrupted_result() {
    require_aer();
    let dir = tmp("resume");
    // Exact observations, no noise: the device's episodes depend on the seeds only, so a
    // resumed run must end where the uninterrupted one does.
    let dev = device("--seed 4");
    let whole = dir.join("whole");
    let o = qrl(&train_args(whole.to_str().unwrap(), &dev), None);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(whole.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["trajectories"], 8);
    let config = std::fs::read_to_string(whole.join("config.toml")).unwrap();
    assert!(config.contains("[device]"), "{config}");

    // The device dies in trajectory 6 of 20 steps (a hello, then per trajectory a start,
    // 21 measures, 20 applies and 21 privileged reads), after the checkpoint of 4.
    let cut = dir.join("cut");
    let d = cut.to_str().unwrap();
    let o = qrl(&train_args(d, &dev), Some(1 + 5 * 63 + 10));
    assert!(!o.status.success(), "the run should fail with the device");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("exited") && e.contains("fault injection") && !e.contains("panicked"),
        "{e}"
    );
    assert!(
        cut.join("checkpoint.safetensors").exists(),
        "no checkpoint was kept"
    );
    let o = qrl(&["train", "--resume", d, "--quiet"], None);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read(cut.join("policy.safetensors")).unwrap(),
        std::fs::read(whole.join("policy.safetensors")).unwrap(),
        "the resumed policy differs from the uninterrupted run's"
    );
    assert_eq!(
        std::fs::read_to_string(cut.join("eval.json")).unwrap(),
        std::fs::read_to_string(whole.join("eval.json")).unwrap()
    );
}

#[test]
#[ignore = "needs python3 with devices/qiskit_aer/requirements.txt; .ci/run runs it"]
fn rollout_on_the_device_matches_the_simulator_and_counts_circuits() {
    require_aer();
    let actions = "0.5,-1,1,0.3,2,-0.4,1,1,0.2,0.1,0.5,-1,1,0.3,2,-0.4,1,1,0.2,0.1";
    let base = [
        "rollout",
        "--preset",
        "single_qubit_quick",
        "--actions",
        actions,
        "--set",
        "env.delta=0",
    ];
    let sim = qrl(&base, None);
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let dev = device("");
    let mut with_device = base.to_vec();
    with_device.extend(["--device", &dev]);
    let on_device = qrl(&with_device, None);
    assert!(
        on_device.status.success(),
        "{}",
        String::from_utf8_lossy(&on_device.stderr)
    );
    let s: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
    let d: serde_json::Value = serde_json::from_slice(&on_device.stdout).unwrap();
    let (fs, fd) = (
        s["final"]["fidelity"].as_f64().unwrap(),
        d["final"]["fidelity"].as_f64().unwrap(),
    );
    assert!((fs - fd).abs() < 1e-9, "fidelity {fs} vs {fd}");
    assert_eq!(s["observations"], d["observations"]);
    assert_eq!(d["circuits"], 0, "exact observations run no circuits");

    // With shots on the device: 2 observables per measurement, 21 measurements.
    with_device.extend(["--set", "env.shots=100"]);
    let shots = qrl(&with_device, None);
    assert!(
        shots.status.success(),
        "{}",
        String::from_utf8_lossy(&shots.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&shots.stdout).unwrap();
    assert_eq!(r["shots"], 21 * 2 * 100);
    assert_eq!(r["circuits"], 21 * 2);
}

#[test]
fn a_device_that_does_not_fit_is_refused_before_a_run_directory_is_written() {
    let dir = tmp("refuse");
    let run = dir.join("run");
    let o = qrl(
        &train_args(run.to_str().unwrap(), "no-such-device-command"),
        None,
    );
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("no-such-device-command"), "{e}");
    assert!(!run.join("checkpoint.safetensors").exists());
}

#[test]
fn a_mismatch_with_a_device_is_refused_by_name_before_the_device_starts() {
    let dir = tmp("mismatch");
    let run = dir.join("run");
    let mut args = train_args(run.to_str().unwrap(), "no-such-device-command");
    args.extend(["--set", "env.mismatch.detuning=[0.05]"]);
    let o = qrl(&args, None);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("env.mismatch"), "{e}");
    assert!(!e.contains("could not be started"), "{e}");
}
