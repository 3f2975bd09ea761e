//! A disk that fills up mid-run: `qrl train` must stop with a clear error naming the file,
//! not panic, and leave no half-written file behind.
//!
//! A real full disk cannot be arranged portably in a test, so the shell's file-size limit
//! stands in for it: with `ulimit -f` a write past the limit fails with `EFBIG` (and
//! `SIGXFSZ`, which the shell ignores so that the process sees the error, as it would see
//! `ENOSPC`). The small config, JSONL log and CSV fit under the limit; the checkpoint
//! (replay buffer and networks) does not.
#![cfg(target_os = "linux")]

use std::path::PathBuf;
use std::process::Command;

mod common;
use common::TINY;

#[test]
fn a_full_disk_is_a_clear_error_and_leaves_no_partial_file() {
    let dir = std::env::temp_dir().join(format!("qrl-full-disk-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let run: PathBuf = dir.join("run");
    // 16 blocks (8 KiB in dash's 512-byte blocks, 16 KiB in bash's): more than the config
    // (~1 KiB) and less than the first checkpoint (the 80 transitions plus the networks
    // of the tiny run, > 30 KiB).
    let script = "trap '' XFSZ; ulimit -f 16 && exec \"$0\" \"$@\"";
    let out = Command::new("sh")
        .arg("-c")
        .arg(script)
        .arg(env!("CARGO_BIN_EXE_qrl"))
        .args(["train", "--preset", "single_qubit_quick", "--quiet"])
        .arg("--run-dir")
        .arg(&run)
        .args(TINY)
        .output()
        .expect("sh runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the write past the limit must fail");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        stderr.contains("checkpoint.safetensors"),
        "the error names the file: {stderr}"
    );
    // The config was written whole; no temporary or partial checkpoint is left.
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("single_qubit_quick"), "{config}");
    let names: Vec<String> = std::fs::read_dir(&run)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !names
            .iter()
            .any(|n| n.contains(".tmp-") || n == "checkpoint.safetensors"),
        "{names:?}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The file size of `run/checkpoint.safetensors` after a tiny run of `n` trajectories.
fn checkpoint_size(dir: &std::path::Path, n: usize) -> u64 {
    let run = dir.join(format!("size{n}"));
    let o = Command::new(env!("CARGO_BIN_EXE_qrl"))
        .args([
            "train",
            "--preset",
            "single_qubit_quick",
            "--quiet",
            "--run-dir",
        ])
        .arg(&run)
        .args(TINY)
        .args(["--set", &format!("train.trajectories={n}")])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::metadata(run.join("checkpoint.safetensors"))
        .unwrap()
        .len()
}

#[test]
fn a_disk_that_fills_after_a_good_checkpoint_keeps_it_and_resumes_exactly() {
    let dir = std::env::temp_dir().join(format!("qrl-full-later-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // Checkpoints every 4 trajectories grow with the replay buffer: a file-size limit
    // between the first's size and the second's lets the first be written and fails the
    // second, as a disk that fills between them would.
    let (first, second) = (checkpoint_size(&dir, 4), checkpoint_size(&dir, 8));
    // bash counts `ulimit -f` in 1 KiB blocks.
    let blocks = first.div_ceil(1024);
    assert!(
        blocks * 1024 < second,
        "no limit fits between checkpoints of {first} and {second} bytes"
    );
    let run = dir.join("run");
    let script = format!("trap '' XFSZ; ulimit -f {blocks} && exec \"$0\" \"$@\"");
    let twelve = ["--set", "train.trajectories=12"];
    let out = Command::new("bash")
        .arg("-c")
        .arg(&script)
        .arg(env!("CARGO_BIN_EXE_qrl"))
        .args([
            "train",
            "--preset",
            "single_qubit_quick",
            "--quiet",
            "--run-dir",
        ])
        .arg(&run)
        .args(TINY)
        .args(twelve)
        .output()
        .expect("bash runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the second checkpoint must fail");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("checkpoint.safetensors"), "{stderr}");
    // The first checkpoint is left (whole: its digest is checked by the resume below)
    // and no temporary file is left.
    let kept = std::fs::metadata(run.join("checkpoint.safetensors"))
        .unwrap()
        .len();
    assert!(kept <= blocks * 1024, "{kept} bytes");
    let names: Vec<String> = std::fs::read_dir(&run)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.contains(".tmp-")), "{names:?}");
    // With room again, the run resumes from it to the uninterrupted run's bytes.
    let resumed = Command::new(env!("CARGO_BIN_EXE_qrl"))
        .args(["train", "--quiet", "--resume"])
        .arg(&run)
        .output()
        .unwrap();
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    let whole = dir.join("whole");
    let o = Command::new(env!("CARGO_BIN_EXE_qrl"))
        .args([
            "train",
            "--preset",
            "single_qubit_quick",
            "--quiet",
            "--run-dir",
        ])
        .arg(&whole)
        .args(TINY)
        .args(twelve)
        .output()
        .unwrap();
    assert!(o.status.success());
    for f in ["policy.safetensors", "eval.json"] {
        assert_eq!(
            std::fs::read(run.join(f)).unwrap(),
            std::fs::read(whole.join(f)).unwrap(),
            "{f}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
