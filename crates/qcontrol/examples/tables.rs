//! The Tables 1-2 protocol for the model-based baselines: 100 runs from random initial
//! controls, mean and standard deviation of the final fidelity at `d = 0`.
//!
//! `cargo run -p qcontrol --release --example tables`

use qcontrol::{
    ControlProblem, EnsembleSpec, GrapeConfig, KrotovConfig, Method, ProtocolParams, SgdConfig,
    run_baseline,
};

fn main() -> qcontrol::Result<()> {
    let t0 = std::time::Instant::now();
    let nominal = ProtocolParams {
        runs: 100,
        seed: 2022,
        ..ProtocolParams::default()
    }
    .check()?;
    let one = ControlProblem::single_qubit()?;
    let two = ControlProblem::two_qubit()?;
    println!("problem  method                    runs  mean      std       best      converged");
    for (name, problem, methods) in [
        (
            "1q",
            &one,
            vec![
                Method::Sgd(SgdConfig::default()),
                Method::Krotov(KrotovConfig::default()),
                Method::Grape(GrapeConfig::default()),
            ],
        ),
        (
            "2q",
            &two,
            vec![
                Method::Krotov(KrotovConfig::default()),
                Method::Grape(GrapeConfig::default()),
            ],
        ),
    ] {
        for m in methods {
            let r = run_baseline(problem, &m, &nominal)?;
            println!(
                "{name}       {:24}  {:4}  {:.6}  {:.6}  {:.6}  {}",
                r.method, r.runs, r.mean, r.std, r.best, r.converged
            );
        }
    }
    // Open-loop robustness at d > 0: robust GRAPE (24 members) vs nominal GRAPE, 20 runs,
    // each scored on the same 500 fresh perturbations.
    for (name, problem, deltas) in [
        ("1q", &one, vec![0.1, 0.5, 1.0]),
        ("2q", &two, vec![0.01, 0.05]),
    ] {
        for d in deltas {
            let proto = ProtocolParams {
                runs: 20,
                seed: 2022,
                eval_delta: d,
                eval_samples: 500,
                ..ProtocolParams::default()
            }
            .check()?;
            for m in [
                Method::Grape(GrapeConfig::default()),
                Method::RobustGrape {
                    config: GrapeConfig::default(),
                    ensemble: EnsembleSpec {
                        delta: d,
                        members: 24,
                        seed: 100,
                    },
                },
            ] {
                let r = run_baseline(problem, &m, &proto)?;
                println!(
                    "{name} d={d:<5} {:24}  {:4}  {:.6}  {:.6}  {:.6}  {}",
                    r.method, r.runs, r.mean, r.std, r.best, r.converged
                );
            }
        }
    }
    println!("elapsed {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}
