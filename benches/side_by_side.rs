//! Side-by-side speed check against the Python anchors, in one run, printing ratios.
//!
//! ```text
//! RAYON_NUM_THREADS=1 cargo bench --bench side_by_side            # both comparisons
//! RAYON_NUM_THREADS=1 cargo bench --bench side_by_side -- env     # qaoa6 env step only
//! RAYON_NUM_THREADS=1 cargo bench --bench side_by_side -- td3     # LSTM-TD3 update only
//! RAYON_NUM_THREADS=1 cargo bench --bench side_by_side -- open    # open-system step only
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
//! * `open`: one T1/T2 step (T1 = 100, T2 = 50 on every qubit) followed by the observed
//!   Pauli expectations, on the one-qubit (`H = -Z/2 + 2X`, observing X, Z) and two-qubit
//!   (`H = -Z1 Z2 / 2` from `|++>`, observing XI, ZI, IX, IZ, XX, ZZ) cases, against our
//!   closed-system step and against QuTiP 5 `mesolve` at `atol = rtol = 1e-12`
//!   (`crates/qsim/tests/reference/mesolve_step_timing.py`, in this repository).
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
            agent.update_from(&buf).expect("update");
        }
        let t0 = Instant::now();
        for _ in 0..n {
            agent.update_from(&buf).expect("update");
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
    let win_batches: Vec<Vec<Vec<usize>>> = (0..20)
        .map(|_| {
            let b = buf.sample_batch(100, 20, &mut rng).expect("batch");
            vec![rows_of(&b.hist_len, 20), rows_of(&b.next_hist_len, 20)]
        })
        .collect();
    let ep_batches: Vec<Vec<Vec<usize>>> = (0..20)
        .map(|_| {
            let e = buf.sample_episodes(100, &mut rng).expect("episodes");
            // One sequence per episode plus the shared empty-history row.
            let mut rows = e.episode_len.clone();
            rows.push(1);
            vec![rows.clone(), rows]
        })
        .collect();
    roofline("windows", &params, &win_batches, ours);
    roofline("episodes", &params, &ep_batches, episodic);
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

/// One matrix product `[m, k] x [k, n]`.
#[derive(Clone, Copy)]
struct Product {
    m: usize,
    k: usize,
    n: usize,
}

fn p3(m: usize, k: usize, n: usize) -> Product {
    Product { m, k, n }
}

/// Packed rows per window (an empty history keeps one placeholder row; see `td3::Packing`).
fn rows_of(lengths: &[usize], l: usize) -> Vec<usize> {
    lengths.iter().map(|&n| n.min(l).max(1)).collect()
}

/// Matrix-product FLOPs of one update at the default network shapes, and the time the
/// machine's GEMM (candle's `matmul`, the kernel the update calls) needs for the same
/// products, from the sequence lengths of sampled batches (`[current, next]` rows per
/// sequence). Counts only products: 2 m k n per `[m, k] x [k, n]`, backward as twice the
/// forward. Per update, averaged over the policy delay of 2: three target memory passes on
/// `h_{t+1}`, two critic passes on `h_t` with backward (x3), and every second update the
/// actor pass with backward (x3) plus the critic's detached pass (x1); the heads likewise.
fn roofline(mode: &str, p: &td3::Td3Params, batches: &[Vec<Vec<usize>>], update_ms: f64) {
    use candle_core::{Device, Tensor};
    let h = p.hidden;
    let (obs, act) = (2usize, 1usize);
    let pre = p.mem_pre_layers[0];
    let dev = Device::Cpu;
    let mm = |m: usize, k: usize, n: usize| 2.0 * (m * k * n) as f64;
    // Forward products of one memory pass over sequences of `rows` packed rows.
    let mem_shapes = |rows: &[usize]| {
        let total: usize = rows.iter().sum();
        let longest = rows.iter().copied().max().unwrap_or(0);
        let mut shapes = vec![p3(total, obs + act, pre), p3(total, pre, 4 * h)];
        for k in 1..longest {
            // Step 0 starts from h = 0, so the first recurrent product is skipped.
            let active = rows.iter().filter(|&&r| r > k).count();
            shapes.push(p3(active, h, 4 * h));
        }
        shapes
    };
    let b = |rows: &[usize]| rows.len();
    let critic_head = |n: usize| {
        vec![
            p3(n, obs + act, p.cur_layers[0]),
            p3(n, p.cur_layers[0], p.cur_layers[1]),
            p3(n, h + p.cur_layers[1], p.comb_layers[0]),
            p3(n, p.comb_layers[0], 1),
        ]
    };
    let actor_head = |n: usize| {
        vec![
            p3(n, obs, p.cur_layers[0]),
            p3(n, p.cur_layers[0], p.cur_layers[1]),
            p3(n, h + p.cur_layers[1], p.comb_layers[0]),
            p3(n, p.comb_layers[0], act),
        ]
    };
    let flops = |shapes: &[Product]| shapes.iter().map(|s| mm(s.m, s.k, s.n)).sum::<f64>();
    // Time the forward products of `shapes` with candle, seconds per pass.
    let time_shapes = |shapes: &[Product]| {
        let ops: Vec<(Tensor, Tensor)> = shapes
            .iter()
            .map(|&Product { m, k, n }| {
                let a = Tensor::ones((m.max(1), k), candle_core::DType::F32, &dev).expect("a");
                let w = Tensor::ones((k, n), candle_core::DType::F32, &dev).expect("w");
                (a, w)
            })
            .collect();
        let reps = 20;
        let t0 = Instant::now();
        for _ in 0..reps {
            for (a, w) in &ops {
                std::hint::black_box(a.matmul(w).expect("matmul"));
            }
        }
        t0.elapsed().as_secs_f64() / reps as f64
    };
    let (mut total_flops, mut gemm_s) = (0.0, 0.0);
    for batch in batches {
        let (cur, next) = (&batch[0], &batch[1]);
        let (m_cur, m_next) = (mem_shapes(cur), mem_shapes(next));
        let n = b(cur);
        let (ch, ah) = (critic_head(n), actor_head(n));
        // Multiplicities: forward-only = 1, with backward = 3; actor terms halved.
        let terms: [(&[Product], f64); 7] = [
            (&m_next, 3.0),
            (&ah, 1.0),
            (&ch, 2.0),
            (&m_cur, 2.0 * 3.0),
            (&ch, 2.0 * 3.0 + 0.5 * 3.0),
            (&m_cur, 0.5 * (3.0 + 1.0)),
            (&ah, 0.5 * 3.0),
        ];
        for (shapes, mult) in terms {
            total_flops += mult * flops(shapes);
            gemm_s += mult * time_shapes(shapes);
        }
    }
    let nb = batches.len() as f64;
    let (f, g) = (total_flops / nb, gemm_s / nb);
    let achieved = f / (update_ms * 1e-3) / 1e9;
    let limit = f / g / 1e9;
    println!(
        "  gflops: {mode}: {:.2} GFLOP of products per update -> {achieved:.1} GFLOP/s achieved; \
         GEMM at the same shapes {limit:.1} GFLOP/s ({:.1} ms): {:.0}% of the limit",
        f / 1e9,
        g * 1e3,
        100.0 * achieved / limit
    );
}

/// The output of `mesolve_step_timing.py`, or `None` (with a message) when QuTiP is missing.
fn mesolve_figures() -> Option<String> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("crates/qsim/tests/reference/mesolve_step_timing.py");
    let out = Command::new("python3").arg(&script).output().ok()?;
    if !out.status.success() {
        println!(
            "  (QuTiP reference failed: {})",
            String::from_utf8_lossy(&out.stderr).trim()
        );
        return None;
    }
    Some(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The number after `prefix` on the line that starts with it.
fn figure_after(text: &str, prefix: &str) -> Option<f64> {
    let line = text.lines().find(|l| l.starts_with(prefix))?;
    line[prefix.len()..].split_whitespace().next()?.parse().ok()
}

/// Nanoseconds per step (step plus expectations) of `f`, best of 5 repeats.
fn best_ns(steps: usize, mut f: impl FnMut(usize)) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t0 = Instant::now();
        for k in 0..steps {
            f(k);
        }
        best = best.min(t0.elapsed().as_secs_f64() * 1e9 / steps as f64);
    }
    best
}

fn open_bench() {
    use qsim::{
        CoherenceTimes, Decoherence, DensityMatrix, Hamiltonian, LindbladPropagator, PauliString,
        PauliSum, Propagator, StateVector,
    };
    println!(
        "open-system step (T1 = 100, T2 = 50) + observed expectations, against closed and QuTiP mesolve"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(29);
    let a: Vec<f64> = (0..64).map(|_| rng.random_range(-5.0..5.0)).collect();
    let mut ours = Vec::new();
    for (n, h, psi, labels) in [
        (1, "-0.5 Z + 2 X", "0", vec!["X", "Z"]),
        (
            2,
            "-0.5 Z1 Z2",
            "++",
            vec!["XI", "ZI", "IX", "IZ", "XX", "ZZ"],
        ),
        // A dense control: the closed step has no diagonal fast path here.
        (
            2,
            "-0.5 Z1 Z2 + X1 + X2",
            "++",
            vec!["XI", "ZI", "IX", "IZ", "XX", "ZZ"],
        ),
    ] {
        let h_label = h;
        let h = Hamiltonian::pauli_sum(PauliSum::parse(h, n).expect("sum"));
        let psi = StateVector::from_label(psi).expect("label");
        let obs: Vec<PauliString> = labels
            .iter()
            .map(|l| PauliString::parse_dense(l).expect("label"))
            .collect();
        let dec = Decoherence::uniform(n, CoherenceTimes::new(100.0, 50.0)).expect("times");
        let mut open = LindbladPropagator::new(&h, &dec).expect("propagator");
        let mut closed = Propagator::new(&h).expect("propagator");
        let mut rho = DensityMatrix::from_pure(&psi).expect("state");
        let mut state = psi.clone();
        let mut out = vec![0.0; obs.len()];
        let steps = 20_000;
        let open_ns = best_ns(steps, |k| {
            open.apply(a[k % 64], &mut rho).expect("step");
            rho.expectations(&obs, &mut out).expect("expectations");
        });
        let closed_ns = best_ns(steps, |k| {
            closed.apply(a[k % 64], &mut state).expect("step");
            qsim::expectations(&obs, &state, &mut out).expect("expectations");
        });
        println!(
            "  rust:   {n} qubit(s), H = {h_label}: open {open_ns:.0} ns/step, closed {closed_ns:.0} ns/step: open costs {:.2}x closed",
            open_ns / closed_ns
        );
        // The QuTiP reference solves the first Hamiltonian of each size.
        if !ours.iter().any(|&(m, _)| m == n) {
            ours.push((n, open_ns));
        }
    }
    if let Some(text) = mesolve_figures() {
        for line in text.lines() {
            println!("  python: {line}");
        }
        for (n, open_ns) in ours {
            let prefix = format!("{n} qubit(s), atol=rtol=1e-12: mesolve + expectations: ");
            if let Some(us) = figure_after(&text, &prefix) {
                println!(
                    "  ratio:  {n} qubit(s): rust is {:.0}x faster than QuTiP mesolve",
                    us * 1e3 / open_ns
                );
            }
        }
    }
}

fn main() {
    // `cargo bench` passes `--bench`; the first other argument picks a comparison.
    let which = std::env::args().skip(1).find(|a| !a.starts_with("--"));
    match which.as_deref() {
        Some("env") => env_bench(),
        Some("td3") => td3_bench(),
        Some("open") => open_bench(),
        _ => {
            env_bench();
            td3_bench();
            open_bench();
        }
    }
}
