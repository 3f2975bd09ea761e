//! The files a run writes: plain safetensors that other tools read, and run directories of
//! the earlier layout converted by `qrl upgrade` so they resume where they stopped (bit for
//! bit on the fixtures' kind of CPU, to the last bits of the matrix kernels elsewhere).
//!
//! The fixtures in `tests/data/` were written by the `qrl` of the earlier layout:
//! `legacy_run` is `qrl train --preset single_qubit_quick --run-dir half --stop-after 4
//! --quiet` with the overrides `train.trajectories=8`, `train.epoch_trajectories=4`,
//! `train.checkpoint_every=4`, `agent.hidden=8`, `agent.mem_pre_layers=[8]`,
//! `agent.cur_layers=[8]`, `agent.comb_layers=[8]`, `agent.batch_size=16`,
//! `agent.buffer_capacity=100`, `agent.start_steps=20`, `agent.update_after=20`,
//! `agent.update_every=10`, `eval.trajectories=20`; `legacy_full` holds `policy.ckpt` and
//! `eval.json` of the same run trained to its end without stopping (on a 2-core AMD EPYC
//! without AVX-512).
//!
//! The records under `docs/data` stay readable: every run configuration there loads with
//! the current loader, so `qrl report`, `qrl eval` and reruns work on them.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn qrl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_qrl"))
        .args(args)
        .output()
        .expect("the qrl binary runs")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("qrl-files-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn agent_mean(eval_json: &Path) -> f64 {
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(eval_json).unwrap()).unwrap();
    v["agent"]["mean"].as_f64().unwrap()
}

#[test]
fn an_old_run_directory_is_refused_with_the_fix_then_upgraded_and_resumed_exactly() {
    let dir = tmp("upgrade").join("run");
    copy_dir(&data("legacy_run"), &dir);
    let d = dir.to_str().unwrap();
    // Refused, with the command that converts it.
    let o = qrl(&["train", "--resume", d, "--quiet"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("qrl upgrade") && err.contains("checkpoint.bin"),
        "{err}"
    );
    // Converted: new files written, old ones kept.
    let out = ok(&qrl(&["upgrade", d]));
    assert!(out.contains("checkpoint.safetensors"), "{out}");
    for f in [
        "checkpoint.bin.old",
        "config.toml.old",
        "checkpoint.safetensors",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(config.contains("[train]") && !config.contains("\n[agent]\nstart_steps"));
    assert!(ok(&qrl(&["upgrade", d])).contains("already in the current layout"));
    // Resumed to its end: the same policy and evaluation as the old run trained in one go.
    ok(&qrl(&["train", "--resume", d, "--quiet"]));
    let full = tmp("upgrade-full").join("full");
    copy_dir(&data("legacy_full"), &full);
    ok(&qrl(&["upgrade", full.to_str().unwrap()]));
    let a = rl_core_tensors(&dir.join("policy.safetensors"));
    let b = rl_core_tensors(&full.join("policy.safetensors"));
    // The fixtures were trained on a CPU without AVX-512; on one with it the matrix
    // kernels round differently in the last bits (seen: 3e-8 per weight, 1e-7 on the
    // mean), so the comparison allows 1e-6. A resume that lost any state (optimiser,
    // replay buffer, random streams) moves weights by orders of magnitude more.
    assert_eq!(a.len(), b.len());
    for ((na, sa, da), (nb, sb, db)) in a.iter().zip(&b) {
        assert_eq!((na, sa), (nb, sb));
        let worst = f32s(da)
            .zip(f32s(db))
            .map(|(x, y)| (x - y).abs())
            .fold(0.0_f32, f32::max);
        assert!(
            worst <= 1e-6,
            "{na}: the resumed run's weights differ by {worst}"
        );
    }
    let (ma, mb) = (
        agent_mean(&dir.join("eval.json")),
        agent_mean(&full.join("eval.json")),
    );
    assert!((ma - mb).abs() <= 1e-6, "{ma} vs {mb}");
}

/// Little-endian f32 values of a tensor's bytes.
fn f32s(bytes: &[u8]) -> impl Iterator<Item = f32> + '_ {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

/// The tensors of a safetensors file, by name: (shape, little-endian bytes).
fn rl_core_tensors(path: &Path) -> Vec<(String, Vec<usize>, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut v: Vec<_> = st
        .iter()
        .map(|(n, t)| (n.to_owned(), t.shape().to_vec(), t.data().to_vec()))
        .collect();
    v.sort();
    v
}

/// Python's `safetensors` reads a policy written by `qrl train`: names, shapes and values
/// as the Rust reader sees them. Needs `python3` with `safetensors` and `numpy`, so a plain
/// `cargo test` ignores it; `.ci/run` installs them and runs it.
#[test]
#[ignore = "needs python3 with safetensors and numpy; .ci/run runs it"]
fn a_policy_file_loads_in_python_safetensors() {
    let probe = Command::new("python3")
        .args(["-c", "import safetensors.numpy, numpy"])
        .output();
    assert!(
        probe.map(|o| o.status.success()).unwrap_or(false),
        "python3 cannot import safetensors and numpy: pip install safetensors numpy"
    );
    let dir = tmp("python").join("run");
    let d = dir.to_str().unwrap();
    ok(&qrl(&[
        "train",
        "--preset",
        "single_qubit_quick",
        "--run-dir",
        d,
        "--quiet",
        "--no-eval",
        "--set",
        "train.trajectories=4",
        "--set",
        "train.epoch_trajectories=2",
        "--set",
        "agent.hidden=8",
        "--set",
        "train.start_steps=10",
        "--set",
        "train.update_after=10",
    ]));
    let policy = dir.join("policy.safetensors");
    // What Rust reads, for Python to compare against: the name, the shape and the bits of
    // every entry of every tensor.
    let expected: Vec<String> = rl_core_tensors(&policy)
        .iter()
        .map(|(n, shape, bytes)| {
            let bits: Vec<String> = bytes
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]).to_string())
                .collect();
            format!("{n} {shape:?} {}", bits.join(","))
        })
        .collect();
    assert!(
        expected
            .iter()
            .any(|l| l.starts_with("actor.lstm.weight_ih_l0 [32, "))
    );
    let script = r#"
import json, sys
import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file
path = sys.argv[1]
tensors = load_file(path)
with safe_open(path, "np") as f:
    meta = f.metadata()
assert "td3.policy" in meta and "sha256" in meta, sorted(meta)
json.loads(meta["td3.policy"])
for name in sorted(tensors):
    t = tensors[name]
    assert t.dtype == np.float32, (name, t.dtype)
    shape = "[" + ", ".join(str(d) for d in t.shape) + "]"
    bits = ",".join(str(int(b)) for b in t.reshape(-1).view(np.uint32))
    print(f"{name} {shape} {bits}")
"#;
    let o = Command::new("python3")
        .args(["-c", script, policy.to_str().unwrap()])
        .output()
        .unwrap();
    let got = ok(&o);
    let got: Vec<&str> = got.lines().collect();
    assert_eq!(got, expected.iter().map(String::as_str).collect::<Vec<_>>());
}

/// Every `config.toml` under `dir`, recursively.
fn configs_under(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            configs_under(&path, out);
        } else if path.file_name().is_some_and(|n| n == "config.toml") {
            out.push(path);
        }
    }
}

#[test]
fn every_record_configuration_loads() {
    let records = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/data");
    let mut configs = Vec::new();
    configs_under(&records, &mut configs);
    // The records hold well over a hundred runs; finding none means the walk is broken.
    assert!(
        configs.len() > 100,
        "{} configurations found",
        configs.len()
    );
    let bad: Vec<String> = configs
        .iter()
        .filter_map(|path| {
            let text = std::fs::read_to_string(path).unwrap();
            qrl_experiments::config::ExperimentConfig::from_toml_str(
                &path.display().to_string(),
                &text,
                &[],
            )
            .err()
            .map(|e| e.to_string())
        })
        .collect();
    assert!(
        bad.is_empty(),
        "records that no longer load:\n{}",
        bad.join("\n")
    );
}
