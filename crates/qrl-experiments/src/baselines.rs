//! The model-based baselines of the paper's Tables 1-3 (and the open-loop robust
//! controller the paper lacks), run on exactly the problem a preset describes.
//!
//! The methods themselves live in [`qcontrol`]; this module maps an `[env]` section to a
//! [`qcontrol::ControlProblem`] (same Hamiltonians, initial state, target or energy, step
//! count and bounds as the RL environment) and runs the protocol: `runs` optimisations from
//! seeded random initial controls, each scored on fresh perturbations at the preset's `d`.
//!
//! The deep-RL baselines of Tables 1-2 (`dql`, `pg`) run through the same entry point;
//! they live in [`crate::deep`] (full-state observations, a discrete set of durations).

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
    /// The clairvoyant ceiling at the preset's `d`: every robust-GRAPE run's controls,
    /// re-optimised on each evaluation perturbation as if it were known (best kept)
    /// ([`qcontrol::clairvoyant_open_loop`]): a lower estimate of the per-perturbation
    /// optimum, which no controller can beat on average.
    Clairvoyant,
    /// Zhang et al.'s random-direction finite-difference SGD.
    Sgd,
    /// Krotov-style sequential updates (fidelity objectives).
    Krotov,
    /// TQA-initialised QAOA (energy objectives), one row per depth `p`.
    Tqa,
    /// Deep Q-learning with full-state observations and discrete durations ([`crate::deep`]).
    Dql,
    /// Policy gradient (REINFORCE) with full-state observations and discrete durations.
    Pg,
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
    /// Training episodes per run of `dql`/`pg`; `None` takes the method's default for the
    /// preset ([`crate::deep::default_episodes`]).
    pub episodes: Option<usize>,
    /// Number of evenly spaced durations in the action bounds for `dql`/`pg`
    /// ([`crate::deep::duration_grid`]; 21 gives `-5, -4.5, ..., 5`).
    pub durations: usize,
    /// Reward scale of `dql`/`pg` (`None`: [`crate::deep::DeepOptions::new`]'s default).
    pub reward_scale: Option<f64>,
    /// Reward and stopping rule of `dql`/`pg` (`None`: [`crate::deep::RewardProtocol`]'s
    /// default, the telescoping reward).
    pub reward_protocol: Option<crate::deep::RewardProtocol>,
    /// `key=value` overrides of the `dql`/`pg` hyperparameters (fields of
    /// [`drl::DqnParams`] or [`drl::ReinforceParams`], values in TOML syntax).
    pub drl_overrides: Vec<String>,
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
            episodes: None,
            durations: crate::deep::DEFAULT_DURATIONS,
            reward_scale: None,
            reward_protocol: None,
            drl_overrides: Vec::new(),
        }
    }

    /// The [`crate::deep::DeepOptions`] of a `dql`/`pg` run on the task of `section`: the
    /// method's defaults with this protocol's runs, seed, evaluation samples, episodes,
    /// durations and hyperparameter overrides. `None` for the model-based methods.
    pub fn deep_options(&self, section: &EnvSection) -> Result<Option<crate::deep::DeepOptions>> {
        use crate::deep::{DeepMethod, DeepOptions, apply_params};
        let method = match self.method {
            BaselineMethod::Dql => DeepMethod::Dql,
            BaselineMethod::Pg => DeepMethod::Pg,
            _ => return Ok(None),
        };
        let mut o = DeepOptions::new(method, section, self.episodes);
        o.runs = self.runs;
        o.seed = self.seed;
        o.eval_samples = self.eval_samples;
        o.durations = self.durations;
        if let Some(c) = self.reward_scale {
            o.reward_scale = c;
        }
        if let Some(p) = self.reward_protocol {
            o.reward_protocol = p;
        }
        match method {
            DeepMethod::Dql => o.dqn = apply_params(&o.dqn, &self.drl_overrides)?,
            DeepMethod::Pg => o.pg = apply_params(&o.pg, &self.drl_overrides)?,
        }
        Ok(Some(o))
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
        /// At `d > 0` only: per depth, the nominal optimum scored on fresh perturbations and
        /// the ensemble-robust optimum refined from it (the open-loop robust comparison).
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        robust: Vec<RobustTqa>,
    },
    /// Tables 1-2 style, for the deep-RL methods (`dql`, `pg`).
    Deep(Box<crate::deep::DeepReport>),
    /// The clairvoyant ceiling beside the robust open-loop controller it starts from.
    Clairvoyant {
        /// The robust-GRAPE protocol (every run's controls are a start).
        robust: qcontrol::BaselineReport,
        /// Per evaluation perturbation, the optimum with that perturbation known.
        clairvoyant: qcontrol::Stats,
    },
}

/// TQA at a perturbation strength `d > 0`: the nominal (`d = 0`) optimum and an
/// ensemble-robust optimum, both scored on the same fresh perturbations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobustTqa {
    /// Depth `p`.
    pub p: usize,
    /// Perturbation strength of the training ensemble and of the evaluation.
    pub delta: f64,
    /// Training-ensemble size (perturbations drawn at `delta`).
    pub members: usize,
    /// The nominal TQA optimum scored on the evaluation perturbations.
    pub nominal: qcontrol::Stats,
    /// The nominal optimum's mean ratio over the training ensemble (where L-BFGS starts).
    pub nominal_training_value: f64,
    /// L-BFGS on the training ensemble's mean ratio, from the nominal optimum.
    pub optimized: qcontrol::OptimResult,
    /// That robust optimum scored on the evaluation perturbations.
    pub robust: qcontrol::Stats,
    /// `sum_i |gamma_i| + |beta_i|` of the robust optimum.
    pub total_duration: f64,
    /// The clairvoyant benchmark on the same evaluation perturbations
    /// ([`qcontrol::clairvoyant_open_loop`] from the robust and the nominal optimum, the
    /// better kept per perturbation): each perturbation
    /// known and optimised for. No controller can beat a perturbation's own optimum, so
    /// the gap between this and `robust` is what feedback could gain at most (up to the
    /// local search's shortfall).
    pub clairvoyant: qcontrol::Stats,
}

/// The control problem an `[env]` section describes, as the model-based methods see it
/// (full state, known nominal Hamiltonians, and the decoherence of `env.t1`, `env.t2`).
pub fn control_problem(section: &EnvSection) -> Result<qcontrol::ControlProblem> {
    let problem = closed_control_problem(section)?;
    let env = crate::envs::env_config(section)?;
    Ok(problem.with_decoherence(env.decoherence().cloned())?)
}

/// [`control_problem`] with the controls as `env.mismatch`'s fixed values make them
/// (`qenv::EnvConfig::mismatched_controls`): the model after a perfect calibration of the
/// mismatch (its spreads and drift left out). Privileged: it reads the mismatch.
pub fn calibrated_control_problem(section: &EnvSection) -> Result<qcontrol::ControlProblem> {
    let stated = closed_control_problem(section)?;
    let env = crate::envs::env_config(section)?;
    Ok(qcontrol::ControlProblemParams {
        controls: env.mismatched_controls()?,
        initial: stated.initial().clone(),
        objective: stated.objective().clone(),
        steps: stated.steps(),
        bounds: stated.bounds(),
        decoherence: None,
    }
    .check()?
    .with_decoherence(env.decoherence().cloned())?)
}

fn closed_control_problem(section: &EnvSection) -> Result<qcontrol::ControlProblem> {
    if section.random_states {
        return Err(ExperimentError::invalid(
            "env.random_states",
            "the baselines optimise one fixed initial/target pair",
        ));
    }
    let steps = |default_p: usize| section.p.unwrap_or(default_p).saturating_mul(2);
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
        EnvPreset::Custom => custom_problem(section)?,
    })
}

/// A custom problem as the model-based methods see it: its controls, fixed initial state,
/// target (or cost), steps and action bounds.
fn custom_problem(section: &EnvSection) -> Result<qcontrol::ControlProblem> {
    let env = crate::envs::env_config(section)?;
    let initial = env.fixed_initial().cloned().ok_or_else(|| {
        ExperimentError::invalid("env.initial", "the baselines need a fixed initial state")
    })?;
    let objective = match (env.fixed_target(), env.cost()) {
        (Some(target), _) => qcontrol::Objective::Fidelity {
            target: target.clone(),
        },
        (None, Some(h)) => qcontrol::Objective::Energy { h: h.clone() },
        (None, None) => {
            return Err(ExperimentError::invalid(
                "env.target",
                "the baselines need a fixed target state or a cost",
            ));
        }
    };
    let spec = env.spec();
    Ok(qcontrol::ControlProblemParams {
        controls: env.controls().to_vec(),
        initial,
        objective,
        steps: spec.horizon,
        bounds: qcontrol::Bounds {
            low: spec.action_low[0],
            high: spec.action_high[0],
        },
        decoherence: None,
    }
    .check()?)
}

/// Runs a baseline on the problem of `config`'s `[env]` section.
pub fn run(config: &ExperimentConfig, opts: &BaselineOptions) -> Result<BaselineOutput> {
    let env = &config.env;
    if !env.mismatch.is_none() {
        return Err(ExperimentError::invalid(
            "env.mismatch",
            "the model-based baselines are designed and scored on the stated model; score \
             their sequence under the mismatch with `qrl rollout --actions`",
        ));
    }
    if env.delta_low.is_some() {
        return Err(ExperimentError::invalid(
            "env.delta_low",
            "the baselines optimise and score at one strength: run them at each d of the spread",
        ));
    }
    if opts.method == BaselineMethod::Tqa {
        if env.preset != EnvPreset::Qaoa {
            return Err(ExperimentError::invalid(
                "method",
                "TQA needs a QAOA preset",
            ));
        }
        let tqa_cfg = qcontrol::TqaParams::default().check()?;
        let mut rows = Vec::with_capacity(opts.tqa_depths.len());
        let mut robust = Vec::new();
        for &p in &opts.tqa_depths {
            let mut section = env.clone();
            section.p = Some(p);
            let problem = control_problem(&section)?;
            let row = qcontrol::tqa(&problem, &tqa_cfg)?;
            if env.delta > 0.0 {
                robust.push(robust_tqa(
                    &problem,
                    &row,
                    env.delta,
                    opts,
                    config.eval.seed,
                )?);
            }
            rows.push(row);
        }
        return Ok(BaselineOutput::Tqa { rows, robust });
    }
    if let Some(deep) = opts.deep_options(env)? {
        return Ok(BaselineOutput::Deep(Box::new(crate::deep::run(
            config, &deep,
        )?)));
    }
    if !opts.drl_overrides.is_empty()
        || opts.episodes.is_some()
        || opts.reward_scale.is_some()
        || opts.reward_protocol.is_some()
    {
        return Err(ExperimentError::invalid(
            "--param/--episodes/--reward-scale/--reward-protocol",
            "only the deep-RL methods (dql, pg) take these",
        ));
    }
    if opts.method == BaselineMethod::Clairvoyant && env.delta == 0.0 {
        return Err(ExperimentError::invalid(
            "env.delta",
            "the clairvoyant ceiling needs perturbations (d > 0)",
        ));
    }
    let problem = control_problem(env)?;
    let method = match opts.method {
        BaselineMethod::Grape => qcontrol::Method::Grape(qcontrol::GrapeParams::default().check()?),
        BaselineMethod::RobustGrape | BaselineMethod::Clairvoyant => {
            qcontrol::Method::RobustGrape {
                config: qcontrol::GrapeParams::default().check()?,
                ensemble: qcontrol::EnsembleSpec {
                    delta: env.delta,
                    members: opts.members,
                    seed: opts.seed ^ 0xE75E,
                },
            }
        }
        BaselineMethod::Sgd => qcontrol::Method::Sgd(qcontrol::SgdParams::default().check()?),
        BaselineMethod::Krotov => {
            qcontrol::Method::Krotov(qcontrol::KrotovParams::default().check()?)
        }
        BaselineMethod::Tqa | BaselineMethod::Dql | BaselineMethod::Pg => {
            unreachable!("handled above")
        }
    };
    let protocol = qcontrol::ProtocolParams {
        runs: opts.runs,
        seed: opts.seed,
        eval_delta: env.delta,
        eval_samples: opts.eval_samples,
        eval_seed: config.eval.seed,
    }
    .check()?;
    let report = qcontrol::run_baseline(&problem, &method, &protocol)?;
    if opts.method == BaselineMethod::Clairvoyant {
        let starts: Vec<Vec<f64>> = report
            .outcomes
            .iter()
            .map(|o| o.result.controls.clone())
            .collect();
        let clairvoyant = qcontrol::clairvoyant_open_loop(
            &problem,
            &starts,
            env.delta,
            opts.eval_samples,
            config.eval.seed,
            &qcontrol::GrapeParams::default().check()?,
        )?;
        return Ok(BaselineOutput::Clairvoyant {
            robust: report,
            clairvoyant,
        });
    }
    Ok(BaselineOutput::Protocol(report))
}

/// The robust stage of TQA at `delta > 0` (see [`RobustTqa`]): `opts.members`
/// perturbations from `opts.seed`, `opts.eval_samples` fresh ones from `eval_seed`.
fn robust_tqa(
    problem: &qcontrol::ControlProblem,
    nominal: &qcontrol::TqaResult,
    delta: f64,
    opts: &BaselineOptions,
    eval_seed: u64,
) -> Result<RobustTqa> {
    let score = |controls: &[f64]| {
        qcontrol::evaluate_open_loop(problem, controls, delta, opts.eval_samples, eval_seed)
    };
    let mut ensemble =
        qcontrol::Ensemble::sampled(problem, delta, opts.members, opts.seed ^ 0xE75E)?;
    let nominal_training_value = ensemble.value(&nominal.coefficients)?;
    let optimized = qcontrol::grape_ensemble(
        &mut ensemble,
        &nominal.coefficients,
        &qcontrol::GrapeParams::default().check()?,
    )?;
    // Both optima as starts: at d = 0.05 on qaoa6 each wins on some perturbations.
    let clairvoyant = qcontrol::clairvoyant_open_loop(
        problem,
        &[optimized.controls.clone(), nominal.coefficients.clone()],
        delta,
        opts.eval_samples,
        eval_seed,
        &qcontrol::GrapeParams::default().check()?,
    )?;
    Ok(RobustTqa {
        clairvoyant,
        p: nominal.p,
        delta,
        members: opts.members,
        nominal: score(&nominal.coefficients)?,
        nominal_training_value,
        robust: score(&optimized.controls)?,
        total_duration: optimized.controls.iter().map(|x| x.abs()).sum(),
        optimized,
    })
}

/// The result as Markdown table rows, in the layout of the paper's tables.
pub fn table(config: &ExperimentConfig, out: &BaselineOutput) -> String {
    match out {
        BaselineOutput::Protocol(r) => format!(
            "| method | preset | d (evaluation) | runs | mean | std | best | converged |\n|---|---|---|---|---|---|---|---|\n| {} | {} | {} | {} | {:.6} | {:.6} | {:.6} | {}/{} |\n",
            r.method, config.name, r.eval_delta, r.runs, r.mean, r.std, r.best, r.converged, r.runs
        ),
        BaselineOutput::Deep(r) => format!(
            "| method | preset | d (evaluation) | runs | mean | std | best | worst | episodes/run | do nothing | best of last 10 % training episodes (mean ± std) |\n|---|---|---|---|---|---|---|---|---|---|---|\n| {} | {} | {} | {} | {:.6} | {:.6} | {:.6} | {:.6} | {} | {:.6} | {:.6} ± {:.6} |\n",
            r.method,
            config.name,
            r.eval_delta,
            r.runs,
            r.mean,
            r.std,
            r.best,
            r.worst,
            r.episodes,
            r.do_nothing,
            r.best_recent_mean,
            r.best_recent_std
        ),
        BaselineOutput::Clairvoyant {
            robust: r,
            clairvoyant: c,
        } => format!(
            "| method | preset | d (evaluation) | mean ± std (n) | worst | best |\n|---|---|---|---|---|---|\n| robust GRAPE, best of {} runs, open loop | {} | {} | {:.6} | — | — |\n| clairvoyant (each perturbation known, L-BFGS from every run) | {} | {} | {:.6} ± {:.6} ({}) | {:.6} | {:.6} |\n",
            r.runs,
            config.name,
            r.eval_delta,
            r.best,
            config.name,
            r.eval_delta,
            c.mean,
            c.std,
            c.n,
            c.min,
            c.max
        ),
        BaselineOutput::Tqa { rows, robust } => {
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
            if !robust.is_empty() {
                s.push_str(
                    "\n| method | p | d (evaluation) | approximation ratio (mean ± std, n) | total duration | coefficients |\n|---|---|---|---|---|---|\n",
                );
                for (r, nominal) in robust.iter().zip(rows) {
                    let c: Vec<String> = r
                        .optimized
                        .controls
                        .iter()
                        .map(|x| format!("{x:.5}"))
                        .collect();
                    s.push_str(&format!(
                        "| TQA optimum (d = 0), open loop | {} | {} | {:.6} ± {:.6} ({}) | {:.5} | as above |\n",
                        r.p, r.delta, r.nominal.mean, r.nominal.std, r.nominal.n, nominal.total_duration
                    ));
                    s.push_str(&format!(
                        "| robust TQA (M = {}), open loop | {} | {} | {:.6} ± {:.6} ({}) | {:.5} | {} |\n",
                        r.members,
                        r.p,
                        r.delta,
                        r.robust.mean,
                        r.robust.std,
                        r.robust.n,
                        r.total_duration,
                        c.join(", ")
                    ));
                    s.push_str(&format!(
                        "| clairvoyant (each perturbation known, L-BFGS from both optima) | {} | {} | {:.6} ± {:.6} ({}) | — | per perturbation |\n",
                        r.p, r.delta, r.clairvoyant.mean, r.clairvoyant.std, r.clairvoyant.n
                    ));
                }
            }
            s
        }
    }
}
