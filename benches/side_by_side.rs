//! Side-by-side speed check against the Python anchors, in one run, printing ratios.
//!
//! ```text
//! RAYON_NUM_THREADS=1 cargo bench --bench side_by_side            # both comparisons
//! RAYON_NUM_THREADS=1 cargo bench --bench side_by_side -- env     # qaoa6 env step only
//! RAYON_NUM_THREADS=1 cargo bench --bench side_by_side -- td3     # LSTM-TD3 update only
//! ```
//!
//! * `env`: a whole qaoa6 trajectory through `qenv` (p = 5, d = 0.01: a fresh perturbation
//!   and two eigendecompositions per trajectory, 10 steps, 15 ⟨ZZ⟩ per step) against
//!   `shared/reference/qaoa6_env_step_bench.py` (NumPy), per step.
//! * `td3`: one complete TD3 update at LSTM-TD3 shapes (batch 100, history 20, 128 units,
//!   obs 2, act 1) against `shared/reference/lstm_td3_update_bench.py --threads 1` (PyTorch),
//!   with per-transition windows (the default, as PyTorch does it) and with episode batching
//!   (`Batching::Episodes`: 5 whole episodes of 20 steps, one LSTM pass each), both also as
//!   transitions learned per second against PyTorch's (100 transitions per update).
//!
//! The Python side is skipped with a message when the script or its packages are missing.
//! The reference scripts are looked up in `$QRL_REFERENCE_DIR`, else `../shared/reference`.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use qenv::Env;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn reference_dir() -> PathBuf {
    std::env::var_os("QRL_REFERENCE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/reference"))
}

/// Runs a reference script and returns the number printed before `unit`.
fn python_figure(script: &str, args: &[&str], unit: &str) -> Option<f64> {
    let path = reference_dir().join(script);
    if !path.exists() {
        println!("  (python reference {} not found: skipped)", path.display());
        return None;
    }
    let out = Command::new("python3")
        .arg(&path)
        .args(args)
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    if !out.status.success() {
        println!(
            "  (python reference failed: {})",
            String::from_utf8_lossy(&out.stderr).trim()
        );
        return None;
    }
    println!("  python: {}", text.trim());
    let before = text.split(unit).next()?;
    before
        .split_whitespace()
        .last()?
        .trim_start_matches(',')
        .parse()
        .ok()
}

fn env_bench() {
    println!("qaoa6 environment step, d = 0.01 (fresh perturbation per trajectory)");
    let config = qenv::presets::qaoa6(0.01).check().expect("preset is valid");
    let mut env = qenv::ControlEnv::new(config).expect("preset builds");
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let trajectories = 400;
    let mut steps = 0usize;
    let mut sink = 0.0f32;
    let t0 = Instant::now();
    for i in 0..trajectories {
        env.reset(i as u64).expect("reset");
        loop {
            let s = env.step(&[rng.random_range(-5.0..5.0)]).expect("step");
            sink += s.observation[0];
            steps += 1;
            if s.terminated || s.truncated {
                break;
            }
        }
    }
    let ours = t0.elapsed().as_secs_f64() * 1e6 / steps as f64;
    println!("  rust:   {ours:.1} us/step ({steps} steps, checksum {sink:.3})");
    if let Some(py) = python_figure(
        "qaoa6_env_step_bench.py",
        &["--steps", "4000", "--delta", "0.01"],
        "us/step",
    ) {
        println!("  ratio:  rust is {:.1}x faster than NumPy", py / ours);
    }
}

fn td3_bench() {
    use td3::{ActionBounds, Agent, Batching, ReplayBuffer, Td3Params, Transition};
    println!("LSTM-TD3 update, batch 100, history 20, 128 units, obs 2, act 1");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut buf = ReplayBuffer::new(2, 1, 4000).expect("buffer");
    let mut o = [0.0f32, 0.0];
    for i in 0..4000 {
        let next = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        buf.push(&Transition {
            obs: &o,
            action: &[rng.random_range(-5.0..5.0)],
            reward: rng.random_range(-1.0..1.0),
            next_obs: &next,
            terminated: false,
            truncated: i % 20 == 19,
        })
        .expect("push");
        o = next;
    }
    let bounds = ActionBounds::uniform(1, -5.0, 5.0).expect("bounds");
    // Mean ms per update over `n` updates after 4 warm-up ones.
    let time_updates = |params: Td3Params, n: usize| {
        let mut agent =
            Agent::new(params.check().expect("valid"), 2, bounds.clone()).expect("agent");
        for _ in 0..4 {
            agent.update(&buf).expect("update");
        }
        let t0 = Instant::now();
        for _ in 0..n {
            agent.update(&buf).expect("update");
        }
        t0.elapsed().as_secs_f64() * 1e3 / n as f64
    };
    let params = Td3Params::default();
    let ours = time_updates(params.clone(), 30);
    println!("  rust:   {ours:.1} ms/update");
    // Episode batching: the batch is every step of round(100 * E / N) whole episodes.
    let sample = buf
        .sample_episodes(params.batch_size, &mut rng)
        .expect("episodes");
    let (episodes, per_update) = (sample.episode_len.len(), sample.transitions.size);
    let episodic = time_updates(
        Td3Params {
            batching: Batching::Episodes,
            ..params.clone()
        },
        30,
    );
    let tps = |transitions: usize, ms: f64| transitions as f64 * 1e3 / ms;
    let (tps_win, tps_ep) = (tps(params.batch_size, ours), tps(per_update, episodic));
    println!(
        "  rust:   {episodic:.1} ms/update with episode batching ({episodes} episodes, {per_update} transitions)"
    );
    println!(
        "  rust:   {tps_win:.0} transitions/s (windows), {tps_ep:.0} transitions/s (episodes): episodes {:.2}x windows",
        tps_ep / tps_win
    );
    if let Some(py) = python_figure(
        "lstm_td3_update_bench.py",
        &[
            "--threads",
            "1",
            "--obs",
            "2",
            "--act",
            "1",
            "--hist",
            "20",
            "--batch",
            "100",
            "--hidden",
            "128",
            "--updates",
            "30",
        ],
        "ms/update",
    ) {
        println!("  ratio:  rust takes {:.2}x the time of PyTorch", ours / py);
        let tps_py = tps(100, py);
        println!(
            "  ratio:  transitions/s vs PyTorch's {tps_py:.0}: windows {:.2}x, episodes {:.2}x",
            tps_win / tps_py,
            tps_ep / tps_py
        );
    }
}

fn main() {
    // `cargo bench` passes `--bench`; the first other argument picks a comparison.
    let which = std::env::args().skip(1).find(|a| !a.starts_with("--"));
    match which.as_deref() {
        Some("env") => env_bench(),
        Some("td3") => td3_bench(),
        _ => {
            env_bench();
            td3_bench();
        }
    }
}
