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
