//! The cost of one open-system episode against N, density matrices against quantum
//! trajectories: the problem of `trajectory_cost` (an Ising chain, a transverse field and a
//! YY chain applied in turn for 3N steps of both signs, observing every Z_j and
//! Z_j Z_{j+1}) at d = 0 with T1 = 40, T2 = 30 on every qubit, beside the closed episode.
//! Preparation (the Liouvillians' or effective Hamiltonians' eigendecompositions, once per
//! configuration at d = 0) and the episode (reset, steps, observations) are timed apart.
//!
//! ```text
//! cargo run -p qenv --example open_cost                 # N = 2..10, 100 trajectories
//! cargo run -p qenv --example open_cost -- 6 --m 32     # chosen N and trajectories
//! cargo run -p qenv --example open_cost -- 6 --m 2000 --expect   # final expectations
//! ```

use std::time::Instant;

use qenv::{Env, EnvParams, OpenMethod};

mod common;
use qsim::CoherenceTimes;

fn problem(n: usize, method: Option<(OpenMethod, usize)>) -> EnvParams {
    let mut p = common::problem(n, 0.0);
    if let Some((method, m)) = method {
        p.decoherence = vec![CoherenceTimes::new(40.0, 30.0)];
        p.open_method = method;
        p.quantum_trajectories = m;
    }
    p
}

/// (preparation s, ms per episode, episodes timed).
fn time(params: &EnvParams) -> Result<(f64, f64, u64), qenv::QenvError> {
    let start = Instant::now();
    let mut env = qenv::ControlEnv::new(params.check()?)?;
    let prep = start.elapsed().as_secs_f64();
    let steps = env.spec().horizon;
    let mut count = 0u64;
    let start = Instant::now();
    while count < 2 || (start.elapsed().as_secs_f64() < 1.0 && count < 10_000) {
        env.reset(count)?;
        for t in 0..steps {
            let a = 0.6 * ((t as f64 + 1.0) * 1.3).sin();
            env.step(&[a])?;
        }
        count += 1;
    }
    Ok((
        prep,
        start.elapsed().as_secs_f64() * 1e3 / count as f64,
        count,
    ))
}

/// The mean and standard error over `m` trajectories of every observable after the last
/// step of one episode (seed 0), as JSON: the numbers `docs/scripts/mcsolve_cost.py`
/// prints for QuTiP's mcsolve on the same problem.
fn expectations(n: usize, m: usize) -> Result<(), qenv::QenvError> {
    use qenv::Backend;
    let config = problem(n, Some((OpenMethod::Trajectories, m))).check()?;
    let mut backend = qenv::QsimBackend::new(&config)?;
    backend.start_episode(0, &qsim::StateVector::plus(n)?)?;
    for t in 0..3 * n {
        backend.apply(t % 3, 0.6 * ((t as f64 + 1.0) * 1.3).sin())?;
    }
    let strings = config.observation().strings();
    let rows: Vec<Vec<f64>> = backend
        .trajectories()
        .iter()
        .map(|t| {
            let mut out = vec![0.0; strings.len()];
            qsim::expectations(strings, t.state(), &mut out).map(|()| out)
        })
        .collect::<qsim::Result<_>>()?;
    let k = rows.len() as f64;
    let mean: Vec<f64> = (0..strings.len())
        .map(|i| rows.iter().map(|r| r[i]).sum::<f64>() / k)
        .collect();
    let se: Vec<f64> = (0..strings.len())
        .map(|i| {
            let var = rows.iter().map(|r| (r[i] - mean[i]).powi(2)).sum::<f64>() / (k - 1.0);
            (var / k).sqrt()
        })
        .collect();
    println!(
        "{{\"n\": {n}, \"trajectories\": {m}, \"final_mean\": {mean:?}, \"final_se\": {se:?}}}"
    );
    Ok(())
}

fn main() -> Result<(), qenv::QenvError> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut m = 100;
    let mut sizes = Vec::new();
    let mut expect = false;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--m" {
            m = it.next().and_then(|v| v.parse().ok()).unwrap_or(m);
        } else if a == "--expect" {
            expect = true;
        } else if let Ok(n) = a.parse() {
            sizes.push(n);
        }
    }
    if expect {
        for &n in &sizes {
            expectations(n, m)?;
        }
        return Ok(());
    }
    if sizes.is_empty() {
        sizes = (2..=10).collect();
    }
    println!(
        "| N | steps | closed ms/episode | density: preparation s, ms/episode | trajectories (M = {m}): preparation s, ms/episode, ms per trajectory |"
    );
    println!("|---|---|---|---|---|");
    for n in sizes {
        let (_, closed, _) = time(&problem(n, None))?;
        // The density matrix stops being practical at 5 qubits (seconds of preparation).
        let density = if n <= 5 {
            let (prep, ms, _) = time(&problem(n, Some((OpenMethod::Density, 1))))?;
            format!("{prep:.3}, {ms:.3}")
        } else {
            "-".to_owned()
        };
        let (prep, ms, _) = time(&problem(n, Some((OpenMethod::Trajectories, m))))?;
        println!(
            "| {n} | {} | {closed:.3} | {density} | {prep:.3}, {ms:.2}, {:.4} |",
            3 * n,
            ms / m as f64
        );
    }
    Ok(())
}
