//! The model-based baselines of the paper's Tables 1-3 (and the open-loop robust
//! controller the paper lacks), run on exactly the problem a preset describes.
//!
//! The methods themselves live in [`qcontrol`]; this module maps an `[env]` section to a
//! [`qcontrol::ControlProblem`] (same Hamiltonians, initial state, target or energy, step
//! count and bounds as the RL environment) and runs the protocol: `runs` optimisations from
//! seeded random initial controls, each scored on fresh perturbations at the preset's `d`.

use serde::{Deserialize, Serialize};

use crate::config::{EnvPreset, EnvSection, ExperimentConfig};
use crate::error::{ExperimentError, Result};

/// A baseline method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BaselineMethod {
    /// GRAPE: exact gradients, L-BFGS, nominal model.
    Grape,
    /// Ensemble-robust GRAPE (sampling-based learning control) at the preset's `d`.
    RobustGrape,
    /// Zhang et al.'s random-direction finite-difference SGD.
    Sgd,
    /// Krotov-style sequential updates (fidelity objectives).
    Krotov,
    /// TQA-initialised QAOA (energy objectives), one row per depth `p`.
    Tqa,
}

/// Options of a baseline run (the protocol, not the problem).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BaselineOptions {
    /// The method.
    pub method: BaselineMethod,
    /// Independent runs from random initial controls (the paper: 100).
    pub runs: usize,
    /// Master seed of the initial controls.
    pub seed: u64,
    /// Training-ensemble size of robust GRAPE.
    pub members: usize,
    /// Fresh perturbations each run is scored on (at the preset's `d`; none at `d = 0`).
    pub eval_samples: usize,
    /// Depths for TQA (Table 3: 5, 7, 9, 11, 13, 15).
    pub tqa_depths: Vec<usize>,
}

impl BaselineOptions {
    /// The defaults of the paper's protocol for `method`.
    pub fn new(method: BaselineMethod) -> Self {
        Self {
            method,
            runs: 100,
            seed: 2022,
            members: 24,
            eval_samples: 500,
            tqa_depths: vec![5, 7, 9, 11, 13, 15],
        }
    }
}

/// What a baseline run produced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum BaselineOutput {
    /// Tables 1-2 style: mean and spread over runs.
    Protocol(qcontrol::BaselineReport),
    /// Table 3 style: one TQA result per depth.
    Tqa {
        /// One result per depth, in the order asked for.
        rows: Vec<qcontrol::TqaResult>,
    },
}

/// The control problem an `[env]` section describes, as the model-based methods see it
/// (full state, known nominal Hamiltonians).
pub fn control_problem(section: &EnvSection) -> Result<qcontrol::ControlProblem> {
    if section.random_states {
        return Err(ExperimentError::invalid(
            "env.random_states",
            "the baselines optimise one fixed initial/target pair",
        ));
    }
    let steps = |default_p: usize| 2 * section.p.unwrap_or(default_p);
    Ok(match section.preset {
        EnvPreset::SingleQubit => {
            let p = qcontrol::ControlProblem::single_qubit()?;
            if steps(10) != p.steps() {
                return Err(ExperimentError::invalid(
                    "env.p",
                    "the 1-qubit baseline problem has 20 steps",
                ));
            }
            p
        }
        EnvPreset::TwoQubit => qcontrol::ControlProblem::spin_chain(2, steps(10))?,
        EnvPreset::SpinChain => {
            qcontrol::ControlProblem::spin_chain(section.n_qubits.unwrap_or(2), steps(10))?
        }
        EnvPreset::Qaoa => {
            let n = section.n_qubits.unwrap_or(6);
            let seed = section
                .instance_seed
                .unwrap_or(qenv::presets::QAOA6_INSTANCE_SEED);
            qcontrol::ControlProblem::qaoa(
                n,
                &qcontrol::qaoa_weights(n, seed),
                section.p.unwrap_or(5),
            )?
        }
    })
}

/// Runs a baseline on the problem of `config`'s `[env]` section.
pub fn run(config: &ExperimentConfig, opts: &BaselineOptions) -> Result<BaselineOutput> {
    let env = &config.env;
    if opts.method == BaselineMethod::Tqa {
        if env.preset != EnvPreset::Qaoa {
            return Err(ExperimentError::invalid(
                "method",
                "TQA needs a QAOA preset",
            ));
        }
        let tqa_cfg = qcontrol::TqaParams::default().check()?;
        let mut rows = Vec::with_capacity(opts.tqa_depths.len());
        for &p in &opts.tqa_depths {
            let mut section = env.clone();
            section.p = Some(p);
            rows.push(qcontrol::tqa(&control_problem(&section)?, &tqa_cfg)?);
        }
        return Ok(BaselineOutput::Tqa { rows });
    }
    let problem = control_problem(env)?;
    let method = match opts.method {
        BaselineMethod::Grape => qcontrol::Method::Grape(qcontrol::GrapeParams::default().check()?),
        BaselineMethod::RobustGrape => qcontrol::Method::RobustGrape {
            config: qcontrol::GrapeParams::default().check()?,
            ensemble: qcontrol::EnsembleSpec {
                delta: env.delta,
                members: opts.members,
                seed: opts.seed ^ 0xE75E,
            },
        },
        BaselineMethod::Sgd => qcontrol::Method::Sgd(qcontrol::SgdParams::default().check()?),
        BaselineMethod::Krotov => {
            qcontrol::Method::Krotov(qcontrol::KrotovParams::default().check()?)
        }
        BaselineMethod::Tqa => unreachable!("handled above"),
    };
    let protocol = qcontrol::ProtocolParams {
        runs: opts.runs,
        seed: opts.seed,
        eval_delta: env.delta,
        eval_samples: opts.eval_samples,
        eval_seed: config.eval.seed,
    }
    .check()?;
    Ok(BaselineOutput::Protocol(qcontrol::run_baseline(
        &problem, &method, &protocol,
    )?))
}

/// The result as Markdown table rows, in the layout of the paper's tables.
pub fn table(config: &ExperimentConfig, out: &BaselineOutput) -> String {
    match out {
        BaselineOutput::Protocol(r) => format!(
            "| method | preset | d (evaluation) | runs | mean | std | best | converged |\n|---|---|---|---|---|---|---|---|\n| {} | {} | {} | {} | {:.6} | {:.6} | {:.6} | {}/{} |\n",
            r.method, config.name, r.eval_delta, r.runs, r.mean, r.std, r.best, r.converged, r.runs
        ),
        BaselineOutput::Tqa { rows } => {
            let mut s = String::from(
                "| method | p | dt | approximation ratio | total duration | coefficients |\n|---|---|---|---|---|---|\n",
            );
            for r in rows {
                let c: Vec<String> = r.coefficients.iter().map(|x| format!("{x:.5}")).collect();
                s.push_str(&format!(
                    "| TQA | {} | {:.2} | {:.6} | {:.5} | {} |\n",
                    r.p,
                    r.dt,
                    r.optimized.value,
                    r.total_duration,
                    c.join(", ")
                ));
            }
            s
        }
    }
}
