//! The model-based open-loop methods (`grape`, `robust-grape`): restarts from random
//! controls, the best kept by the figure of merit each optimised.

use serde::{Deserialize, Serialize};

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use rl_core::splitmix64;

/// The most restarts an open-loop method takes.
const MAX_RUNS: usize = 100_000;

/// What an open-loop method found (`train.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopRecord {
    /// [`qcontrol::Method::name`], e.g. `robust-grape(d=0.1,M=24)`.
    pub method: String,
    /// Restarts.
    pub runs: usize,
    /// Restarts whose optimiser ended normally (not at its iteration limit).
    pub converged: usize,
    /// Each restart's optimised figure of merit (nominal for GRAPE, the training
    /// ensemble's mean for robust GRAPE), in run order.
    pub train_values: Vec<f64>,
    /// The restart kept: the largest `train_values` entry.
    pub best_run: usize,
    /// Its durations, one per step.
    pub controls: Vec<f64>,
    /// Objective-and-gradient evaluations over all restarts, each over every member.
    pub model_evaluations: u64,
}

/// Refuses offsets, scaled actions and spreads (an open-loop sequence is whole durations
/// at one strength), then the problem `model` describes.
fn design_problem(
    config: &ExperimentConfig,
    model: super::DesignModel,
) -> Result<qcontrol::ControlProblem> {
    let env = &config.env;
    if env.action_offset.is_some() || env.tqa_offset_dt.is_some() {
        return Err(ExperimentError::invalid(
            "env.action_offset",
            "an open-loop method plays whole durations: leave the offsets out",
        ));
    }
    if env.action_scale.is_some_and(|s| s != 1.0) {
        return Err(ExperimentError::invalid(
            "env.action_scale",
            "an open-loop method plays durations: leave it at 1",
        ));
    }
    if env.delta_low.is_some() {
        return Err(ExperimentError::invalid(
            "env.delta_low",
            "robust GRAPE optimises at one strength: leave the spread out",
        ));
    }
    match model {
        super::DesignModel::Stated => crate::baselines::control_problem(env),
        super::DesignModel::Calibrated => crate::baselines::calibrated_control_problem(env),
    }
}

/// TQA on `config`'s problem (two controls), then, with `members`, robust GRAPE on that
/// many perturbations at `env.delta` from TQA's optimum (robust TQA); seeds from the run
/// seed, no evaluation draw seen.
///
/// # Errors
/// As [`optimise_open_loop`]; [`qcontrol::QcontrolError`] for a problem TQA cannot take
/// (not two controls, an odd step count, a ramp outside the bounds).
pub fn optimise_tqa(
    config: &ExperimentConfig,
    members: Option<(usize, u64)>,
    model: super::DesignModel,
) -> Result<OpenLoopRecord> {
    let problem = design_problem(config, model)?;
    let tqa = qcontrol::tqa(&problem, &qcontrol::TqaParams::default().check()?)?;
    let scan = tqa.scan.len() as u64;
    let Some((members, max_iters)) = members else {
        return Ok(OpenLoopRecord {
            method: "tqa".to_owned(),
            runs: 1,
            converged: usize::from(tqa.optimized.status.converged()),
            train_values: vec![tqa.optimized.value],
            best_run: 0,
            controls: tqa.coefficients.clone(),
            model_evaluations: scan + tqa.optimized.evaluations,
        });
    };
    let mut ensemble = qcontrol::Ensemble::sampled(
        &problem,
        config.env.delta,
        members,
        splitmix64(config.seed ^ 0xE75E),
    )?;
    let grape = qcontrol::GrapeParams {
        max_iters,
        ..qcontrol::GrapeParams::default()
    }
    .check()?;
    let robust = qcontrol::grape_ensemble(&mut ensemble, &tqa.coefficients, &grape)?;
    Ok(OpenLoopRecord {
        method: format!("robust-tqa(d={},M={members})", config.env.delta),
        runs: 1,
        converged: usize::from(robust.status.converged()),
        train_values: vec![robust.value],
        best_run: 0,
        controls: robust.controls.clone(),
        model_evaluations: scan + tqa.optimized.evaluations + robust.evaluations * members as u64,
    })
}

pub(super) fn check_runs(runs: usize, max_iters: u64) -> Result<()> {
    if !(1..=MAX_RUNS).contains(&runs) {
        return Err(ExperimentError::invalid(
            "method.runs",
            format!("must be in 1..={MAX_RUNS}, got {runs}"),
        ));
    }
    if max_iters == 0 {
        return Err(ExperimentError::invalid("method.max_iters", "must be >= 1"));
    }
    Ok(())
}

/// Optimises an open-loop sequence for `config`'s problem: `runs` restarts of GRAPE
/// (`members = None`, the nominal model) or of robust GRAPE on `members` perturbations at
/// `env.delta`, the seeds derived from the run seed; the restart with the best optimised
/// figure of merit is kept. No evaluation draw is seen. `model` picks the stated model or
/// the calibrated one ([`super::DesignModel`]).
///
/// # Errors
/// [`ExperimentError::InvalidValue`] naming `env.action_offset`, `env.action_scale` or
/// `env.delta_low` (the sequence is of whole durations at one strength); the problem's
/// and the optimiser's errors.
pub fn optimise_open_loop(
    config: &ExperimentConfig,
    runs: usize,
    members: Option<usize>,
    max_iters: u64,
    model: super::DesignModel,
) -> Result<OpenLoopRecord> {
    check_runs(runs, max_iters)?;
    let problem = design_problem(config, model)?;
    let grape = qcontrol::GrapeParams {
        max_iters,
        ..qcontrol::GrapeParams::default()
    }
    .check()?;
    let method = match members {
        None => qcontrol::Method::Grape(grape),
        Some(members) => qcontrol::Method::RobustGrape {
            config: grape,
            ensemble: qcontrol::EnsembleSpec {
                delta: config.env.delta,
                members,
                seed: splitmix64(config.seed ^ 0xE75E),
            },
        },
    };
    // `eval_delta = 0` scores each restart by the nominal model only (cheap); the choice
    // below reads the optimised figure, not that score.
    let protocol = qcontrol::ProtocolParams {
        runs,
        seed: config.seed,
        eval_delta: 0.0,
        eval_samples: 1,
        eval_seed: 0,
    }
    .check()?;
    let report = qcontrol::run_baseline(&problem, &method, &protocol)?;
    let train_values: Vec<f64> = report.outcomes.iter().map(|o| o.train_value).collect();
    let best = report
        .outcomes
        .iter()
        .max_by(|a, b| a.train_value.total_cmp(&b.train_value))
        .ok_or_else(|| ExperimentError::invalid("method.runs", "no restart ran"))?;
    let per_eval = members.unwrap_or(1) as u64;
    Ok(OpenLoopRecord {
        method: report.method.clone(),
        runs,
        converged: report.converged,
        best_run: best.run,
        controls: best.result.controls.clone(),
        model_evaluations: report
            .outcomes
            .iter()
            .map(|o| o.result.evaluations * per_eval)
            .sum(),
        train_values,
    })
}
