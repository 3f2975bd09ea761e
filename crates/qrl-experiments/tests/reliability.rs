//! Nothing silently wrong, nothing lost: the regression tests of `docs/reliability.md`.
//! Each test names the case it covers; every failure must be a clear error naming the key
//! or file, exit non-zero, and leave existing files as they were.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::TINY;

fn qrl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_qrl"))
        .args(args)
        .env_remove("SLURM_ARRAY_TASK_ID")
        .output()
        .expect("the qrl binary runs")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("qrl-rel-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(o: &Output) {
    assert!(o.status.success(), "{}", stderr(o));
}

fn fails_naming(o: &Output, needle: &str) {
    assert!(!o.status.success(), "expected a failure naming `{needle}`");
    let e = stderr(o);
    assert!(e.contains(needle), "stderr does not name `{needle}`: {e}");
    assert!(!e.contains("panicked"), "{e}");
}

fn train(run_dir: &str, extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = [
        "train",
        "--preset",
        "single_qubit_quick",
        "--run-dir",
        run_dir,
        "--quiet",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.extend(TINY.iter().map(|s| s.to_string()));
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

fn run(args: &[String]) -> Output {
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    qrl(&a)
}

#[test]
fn an_epoch_without_updates_checkpoints_and_resumes() {
    // Epochs of 2 trajectories (40 steps) end before the first update (update_after 40 is
    // reached at step 40, but the epoch statistics of epoch 1 see none): the mean loss is
    // undefined, and the checkpoint must still load.
    let dir = tmp("nan");
    let r = dir.join("run");
    let d = r.to_str().unwrap();
    let extra = [
        "--set",
        "train.epoch_trajectories=2",
        "--set",
        "train.update_after=200",
        "--set",
        "train.checkpoint_every=2",
    ];
    let mut first = train(d, &extra);
    first.extend(["--stop-after".into(), "2".into(), "--no-eval".into()]);
    ok(&run(&first));
    let csv = std::fs::read_to_string(r.join("epochs.csv")).unwrap();
    assert!(
        csv.lines().nth(1).unwrap().contains(",,"),
        "empty loss cell: {csv}"
    );
    ok(&qrl(&["train", "--resume", d, "--quiet", "--no-eval"]));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(r.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["trajectories"], 8);
}

fn flip(path: &Path, at: impl Fn(usize) -> Vec<usize>) {
    let mut bytes = std::fs::read(path).unwrap();
    for i in at(bytes.len()) {
        bytes[i] ^= 0x40;
    }
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn corrupt_checkpoints_policies_and_buffers_are_errors_naming_the_file() {
    let dir = tmp("corrupt");
    let r = dir.join("run");
    let d = r.to_str().unwrap();
    let mut first = train(d, &[]);
    first.extend(["--stop-after".into(), "4".into(), "--no-eval".into()]);
    ok(&run(&first));
    let ck = r.join("checkpoint.safetensors");
    let pristine = std::fs::read(&ck).unwrap();
    // 64 flipped bytes in the middle (weights), then one near the end (the buffer's
    // observations are the last tensors by name but one): both caught by the digest.
    for at in [
        Box::new(|n: usize| (n / 2..n / 2 + 64).collect::<Vec<_>>())
            as Box<dyn Fn(usize) -> Vec<usize>>,
        Box::new(|n: usize| vec![n - 9]),
    ] {
        std::fs::write(&ck, &pristine).unwrap();
        flip(&ck, at);
        let o = qrl(&["train", "--resume", d, "--quiet"]);
        fails_naming(&o, "checkpoint.safetensors");
        assert!(
            stderr(&o).contains("corrupt") || stderr(&o).contains("readable"),
            "{}",
            stderr(&o)
        );
    }
    std::fs::write(&ck, &pristine).unwrap();
    ok(&qrl(&["train", "--resume", d, "--quiet"]));
    let policy = r.join("policy.safetensors");
    flip(&policy, |n| vec![n - 5]);
    fails_naming(&qrl(&["eval", d]), "policy.safetensors");
}

#[test]
fn a_run_directory_belongs_to_one_process() {
    let dir = tmp("lock");
    let r = dir.join("run");
    let d = r.to_str().unwrap();
    // A run long enough to still be going when the second one starts.
    let mut long = train(d, &["--set", "train.trajectories=100000"]);
    long.push("--no-eval".into());
    let mut a = Command::new(env!("CARGO_BIN_EXE_qrl"))
        .args(&long)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !r.join("config.toml").exists() && start.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let b = qrl(&["train", "--resume", d, "--quiet"]);
    fails_naming(&b, "in use by another qrl process");
    let c = run(&train(d, &[]));
    fails_naming(&c, "in use by another qrl process");
    // Named as a run directory, not by a flag this command was not given (`--run-dir`
    // here, not `--out`).
    assert!(!String::from_utf8_lossy(&c.stderr).contains("--out"));
    a.kill().unwrap();
    a.wait().unwrap();
    // The lock died with its process: the run resumes (to its first checkpoint or from it).
    let r2 = qrl(&[
        "train",
        "--resume",
        d,
        "--restart",
        "--stop-after",
        "1",
        "--quiet",
    ]);
    ok(&r2);
}

#[test]
fn resume_without_a_checkpoint_refuses_unless_restart_is_asked() {
    let dir = tmp("nockpt");
    let r = dir.join("run");
    let d = r.to_str().unwrap();
    let mut first = train(d, &[]);
    first.extend(["--stop-after".into(), "4".into(), "--no-eval".into()]);
    ok(&run(&first));
    std::fs::remove_file(r.join("checkpoint.safetensors")).unwrap();
    // A temporary file of a write that a kill interrupted.
    let stale = r.join(".checkpoint.safetensors.tmp-999999.safetensors");
    std::fs::write(&stale, b"partial").unwrap();
    let o = qrl(&["train", "--resume", d, "--quiet"]);
    fails_naming(&o, "--restart");
    ok(&qrl(&["train", "--resume", d, "--restart", "--quiet"]));
    assert!(
        !stale.exists(),
        "stale temporary files are removed on resume"
    );
    let leftovers: Vec<String> = std::fs::read_dir(&r)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn a_finished_sweep_job_is_skipped_only_if_it_is_the_same_run() {
    let dir = tmp("sweep");
    let sweep = dir.join("s.toml");
    let out = dir.join("out");
    let write = |extra: &str| {
        let set: Vec<String> = TINY
            .chunks(2)
            .map(|kv| format!("\"{}\"", kv[1]))
            .chain(std::iter::once(format!("\"{extra}\"")))
            .collect();
        std::fs::write(
            &sweep,
            format!(
                "base = \"two_qubit_quick\"\nset = [{}]\n[grid]\n\"env.observables\" = [\"X1,Z2\", \"X1 Z2\"]\n",
                set.join(", ")
            ),
        )
        .unwrap();
    };
    write("eval.seed=1");
    let args = [
        "sweep",
        sweep.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ];
    // "X1,Z2" (two observables) and "X1 Z2" (one) are different problems whose readable
    // names coincide: they must get different directories.
    let o = qrl(&[args[0], args[1], "--out", args[3], "--dry-run"]);
    ok(&o);
    let listing = String::from_utf8_lossy(&o.stdout).into_owned();
    let dirs: Vec<&str> = listing
        .lines()
        .filter_map(|l| l.split(" -> ").nth(1))
        .collect();
    assert_eq!(dirs.len(), 2, "{listing}");
    assert_ne!(dirs[0], dirs[1], "{listing}");
    let o = qrl(&[
        "sweep", args[1], "--out", args[3], "--quiet", "--shard", "0/2",
    ]);
    ok(&o);
    // Every file under the sweep's output, with its bytes and modification time.
    fn snapshot(dir: &Path, into: &mut Vec<(PathBuf, Vec<u8>, std::time::SystemTime)>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                snapshot(&path, into);
            } else {
                let modified = std::fs::metadata(&path).unwrap().modified().unwrap();
                into.push((path.clone(), std::fs::read(&path).unwrap(), modified));
            }
        }
        into.sort();
    }
    let mut before = Vec::new();
    snapshot(&out, &mut before);
    assert!(
        before.iter().any(|(p, _, _)| p.ends_with("summary.json")),
        "the first run finished a job"
    );
    ok(&qrl(&[
        "sweep", args[1], "--out", args[3], "--quiet", "--shard", "0/2",
    ]));
    // Skipped: not one file of the finished job was written again.
    let mut after = Vec::new();
    snapshot(&out, &mut after);
    assert_eq!(before, after);
    // The same job name with another configuration: refused, not skipped.
    write("eval.seed=2");
    let o = qrl(&[
        "sweep", args[1], "--out", args[3], "--quiet", "--shard", "0/2",
    ]);
    fails_naming(&o, "different configuration");
}

#[test]
fn inputs_that_would_be_ignored_or_meaningless_are_refused_before_any_file_is_written() {
    let dir = tmp("meaningless");
    let out = dir.join("runs");
    let o_s = out.to_str().unwrap();
    for (set, needle) in [
        ("env.n_qubits=40", "env.n_qubits"),
        ("env.n_qubits=0", "env.n_qubits"),
        ("env.observables=I", "identity"),
        ("env.delta=1e300", "env.delta"),
        ("eval.trajectories=0", "eval.trajectories"),
        ("env.p=1000000", "env.p"),
        ("env.shots=1000000000000000", "env.shots"),
        ("env.shots=9223372036854775807", "env.shots"),
        ("env.shots=18446744073709551616", "64-bit integer range"),
        ("agent.start_steps=5", "train.start_steps"),
        ("env.action_scale=1e300", "action scale"),
        ("env.tqa_offset_dt=-1e300", "env.tqa_offset_dt"),
        ("env.action_bound=1e300", "action bounds"),
        (HUGE_OFFSET, "action offset"),
        ("env.sigma=1e300", "sigma"),
        ("agent.actor_lr=1e300", "actor_lr"),
        ("agent.critic_lr=2", "critic_lr"),
    ] {
        let o = qrl(&[
            "train",
            "--preset",
            "single_qubit_quick",
            "--out",
            o_s,
            "--set",
            set,
        ]);
        fails_naming(&o, needle);
        let o = qrl(&[
            "show-config",
            "--preset",
            "single_qubit_quick",
            "--set",
            set,
        ]);
        fails_naming(&o, needle);
        assert!(!out.exists(), "{set}: a directory was created");
    }
    for (preset, set) in [
        ("two_qubit_quick", "env.p=0"),
        ("qaoa6_quick", "env.action_low=2"),
    ] {
        let o = qrl(&["show-config", "--preset", preset, "--set", set]);
        assert!(!o.status.success(), "{preset} {set}");
    }
    // Random states would silently replace a problem's own initial and target states.
    let o = qrl(&[
        "show-config",
        "--preset",
        "ghz3",
        "--set",
        "env.random_states=true",
    ]);
    fails_naming(&o, "env.random_states");
    // A control coefficient beyond any physical scale, named by its key.
    let o = qrl(&[
        "show-config",
        "--preset",
        "ghz3",
        "--set",
        "env.controls=[\"1e300 Z1 Z2\", \"-1 X1 - 1 X2 - 1 X3\", \"0.5 Y1 Y2\"]",
    ]);
    fails_naming(&o, "env.controls");
}

/// Twenty reference durations of 1e300 (the one-qubit task has 20 steps).
const HUGE_OFFSET: &str = "env.action_offset=[1e300, 1e300, 1e300, 1e300, 1e300, 1e300, \
    1e300, 1e300, 1e300, 1e300, 1e300, 1e300, 1e300, 1e300, 1e300, 1e300, 1e300, 1e300, \
    1e300, 1e300]";

#[test]
fn slurm_variables_must_describe_one_array() {
    let dir = tmp("slurm");
    let sweep = dir.join("s.toml");
    std::fs::write(&sweep, "base = \"qaoa6\"\n[grid]\nseed = [1, 2, 3]\n").unwrap();
    let sweep_s = sweep.to_str().unwrap();
    let sweep_with = |vars: &[(&str, &str)]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_qrl"));
        c.args(["sweep", sweep_s, "--dry-run"]);
        for (k, v) in vars {
            c.env(k, v);
        }
        c.output().unwrap()
    };
    fails_naming(
        &sweep_with(&[("SLURM_ARRAY_TASK_ID", "1")]),
        "SLURM_ARRAY_TASK_COUNT",
    );
    let o = sweep_with(&[
        ("SLURM_ARRAY_TASK_ID", "2"),
        ("SLURM_ARRAY_TASK_COUNT", "3"),
        ("SLURM_ARRAY_TASK_MIN", "0"),
        ("SLURM_ARRAY_TASK_MAX", "4"),
        ("SLURM_ARRAY_TASK_STEP", "2"),
    ]);
    ok(&o);
    // Shard 1 of 3: job 2 only.
    let listing = String::from_utf8_lossy(&o.stdout);
    assert!(
        listing.contains("job 2/3") && !listing.contains("job 1/3"),
        "{listing}"
    );
}

#[test]
fn listing_one_shard_of_a_million_jobs_is_immediate() {
    let dir = tmp("huge");
    let sweep = dir.join("s.toml");
    let values: Vec<String> = (1..=16).map(|i| i.to_string()).collect();
    let row = values.join(", ");
    std::fs::write(
        &sweep,
        format!(
            "base = \"qaoa6_quick\"\n[grid]\nseed = [{row}]\n\"eval.seed\" = [{row}]\n\"eval.batch\" = [{row}]\n\"eval.trajectories\" = [{row}]\n\"train.trajectories\" = [{row}]\n"
        ),
    )
    .unwrap();
    let start = Instant::now();
    let o = qrl(&[
        "sweep",
        sweep.to_str().unwrap(),
        "--dry-run",
        "--shard",
        "7/262144",
    ]);
    ok(&o);
    assert_eq!(String::from_utf8_lossy(&o.stdout).lines().count(), 4);
    assert!(
        start.elapsed() < Duration::from_secs(30),
        "{:?}",
        start.elapsed()
    );
}

/// A run killed (SIGKILL) once its first checkpoint is on disk and before it finished
/// resumes from that checkpoint (a plain `--resume`, which refuses a run without one) to
/// the uninterrupted run's policy and evaluation, byte for byte. The kill is placed by
/// what is on disk, not by a timer, so it lands mid-run on any machine.
#[test]
fn a_run_killed_after_a_checkpoint_resumes_from_it_to_the_same_result() {
    let dir = tmp("kill-after-checkpoint");
    let long = ["--set", "train.trajectories=120"];
    let whole = dir.join("whole");
    ok(&run(&train(whole.to_str().unwrap(), &long)));
    let killed = dir.join("killed");
    let d = killed.to_str().unwrap().to_owned();
    let args = train(&d, &long);
    let mut child = Command::new(env!("CARGO_BIN_EXE_qrl"))
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let checkpoint = killed.join("checkpoint.safetensors");
    let start = Instant::now();
    while !checkpoint.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before its first checkpoint was seen"
        );
        assert!(start.elapsed() < Duration::from_secs(120), "no checkpoint");
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().expect("the run is still there to kill");
    let status = child.wait().unwrap();
    assert!(!status.success(), "{status:?}: the kill did not land");
    assert!(
        !killed.join("summary.json").exists(),
        "the run had finished when it was killed"
    );
    ok(&qrl(&["train", "--resume", &d, "--quiet"]));
    for f in ["policy.safetensors", "eval.json"] {
        assert_eq!(
            std::fs::read(killed.join(f)).unwrap(),
            std::fs::read(whole.join(f)).unwrap(),
            "{f} differs from the uninterrupted run's"
        );
    }
}

/// A tiny run killed at random moments (during training, checkpoints, evaluation), each
/// time resumed, ends with the same policy and evaluation as an uninterrupted run.
#[test]
fn runs_killed_at_random_moments_resume_to_the_same_result() {
    let dir = tmp("crash");
    let whole = dir.join("whole");
    ok(&run(&train(
        whole.to_str().unwrap(),
        &["--set", "train.trajectories=24"],
    )));
    let reference = std::fs::read(whole.join("policy.safetensors")).unwrap();
    let eval = std::fs::read_to_string(whole.join("eval.json")).unwrap();
    // Kill moments from a fixed sequence (reproducible), spread over a run's duration.
    let mut x: u64 = 0x2545_F491_4F6C_DD1D;
    for trial in 0..3 {
        let r = dir.join(format!("killed{trial}"));
        let d = r.to_str().unwrap().to_owned();
        let args = train(&d, &["--set", "train.trajectories=24"]);
        let mut first = true;
        for _kill in 0..3 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let wait = Duration::from_millis(50 + x % 1200);
            let mut cmd = Command::new(env!("CARGO_BIN_EXE_qrl"));
            if first {
                cmd.args(&args);
            } else {
                cmd.args(["train", "--resume", &d, "--restart", "--quiet"]);
            }
            let mut child = cmd
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            std::thread::sleep(wait);
            let _ = child.kill();
            let _ = child.wait();
            first = !r.join("config.toml").exists();
        }
        let o = if first {
            run(&args)
        } else {
            qrl(&["train", "--resume", &d, "--restart", "--quiet"])
        };
        ok(&o);
        assert_eq!(
            std::fs::read(r.join("policy.safetensors")).unwrap(),
            reference,
            "trial {trial}: the policy differs from the uninterrupted run's"
        );
        assert_eq!(
            std::fs::read_to_string(r.join("eval.json")).unwrap(),
            eval,
            "trial {trial}"
        );
    }
}

/// A stopped run (8 of 16 trajectories, checkpoint at 8) in `dir`, with `extra` settings.
fn stopped(dir: &Path, extra: &[&str]) -> String {
    let d = dir.to_str().unwrap().to_owned();
    let mut args = train(&d, &["--set", "train.trajectories=16"]);
    args.extend(extra.iter().map(|s| s.to_string()));
    args.extend(["--stop-after".to_owned(), "8".to_owned()]);
    ok(&run(&args));
    assert!(dir.join("checkpoint.safetensors").exists());
    d
}

#[test]
fn a_checkpoint_copied_from_another_run_is_refused_by_name() {
    let dir = tmp("foreign-checkpoint");
    let mine = stopped(&dir.join("mine"), &[]);
    let other = stopped(&dir.join("other"), &["--set", "seed=7"]);
    std::fs::copy(
        Path::new(&other).join("checkpoint.safetensors"),
        Path::new(&mine).join("checkpoint.safetensors"),
    )
    .unwrap();
    let o = qrl(&["train", "--resume", &mine, "--quiet"]);
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("checkpoint.safetensors") && e.contains("another run"),
        "{e}"
    );
    // Its own checkpoint still resumes (the digest leaves the training length out).
    ok(&qrl(&[
        "train",
        "--resume",
        &other,
        "--quiet",
        "--set",
        "train.trajectories=20",
    ]));
}

#[test]
fn a_truncated_log_is_refused_and_a_removed_one_starts_anew() {
    let dir = tmp("truncated-log");
    let d = stopped(&dir.join("run"), &[]);
    let log = Path::new(&d).join("log.jsonl");
    let text = std::fs::read_to_string(&log).unwrap();
    std::fs::write(&log, &text[..text.len() / 2]).unwrap();
    let o = qrl(&["train", "--resume", &d, "--quiet"]);
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("log.jsonl") && e.contains("truncated"), "{e}");
    std::fs::remove_file(&log).unwrap();
    ok(&qrl(&["train", "--resume", &d, "--quiet"]));
    // The new log holds the resumed part: its first trajectory is the ninth.
    let first = std::fs::read_to_string(&log).unwrap();
    let first: serde_json::Value = serde_json::from_str(first.lines().next().unwrap()).unwrap();
    assert_eq!(first["index"], 8, "{first}");
}

#[cfg(unix)]
#[test]
fn a_pipe_in_place_of_the_checkpoint_is_refused_not_waited_on() {
    let dir = tmp("fifo");
    let d = stopped(&dir.join("run"), &[]);
    let ck = Path::new(&d).join("checkpoint.safetensors");
    std::fs::remove_file(&ck).unwrap();
    assert!(
        Command::new("mkfifo").arg(&ck).status().unwrap().success(),
        "mkfifo"
    );
    let start = Instant::now();
    let o = qrl(&["train", "--resume", &d, "--quiet"]);
    assert!(start.elapsed() < Duration::from_secs(60));
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("checkpoint.safetensors") && e.contains("not a regular file"),
        "{e}"
    );
}

#[test]
fn a_policy_copied_from_another_run_is_not_evaluated_as_this_run_s() {
    let dir = tmp("foreign-policy");
    let (mine, other) = (dir.join("mine"), dir.join("other"));
    ok(&run(&train(mine.to_str().unwrap(), &[])));
    ok(&run(&train(other.to_str().unwrap(), &["--set", "seed=7"])));
    // Its own policy evaluates; another run's is refused by name.
    ok(&qrl(&["eval", mine.to_str().unwrap()]));
    std::fs::copy(
        other.join("policy.safetensors"),
        mine.join("policy.safetensors"),
    )
    .unwrap();
    let o = qrl(&["eval", mine.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("policy.safetensors") && e.contains("another run"),
        "{e}"
    );
}
