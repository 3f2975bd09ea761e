//! Methods as data: the `[method]` table of an experiment says which method trains the
//! controller, and every method writes the same run directory.
//!
//! ```toml
//! [method]
//! kind = "robust-grape"   # or "td3" (the default), "linear-pg", "feedback-grape", "grape",
//!                         # "tqa", "robust-tqa"
//! runs = 20
//! members = 24
//! ```
//!
//! Each kind holds only its own settings; an unknown key is a parse error that names it.
//! `td3` keeps its settings where they always were, in `[agent]` (the networks) and
//! `[train]` (the loop); those tables belong to it, so another kind refuses them. Every
//! method's seed is the experiment's `seed` (a `seed` key under `[method]` is refused, so
//! no key is read by nothing).
//!
//! A run directory of any kind holds `config.toml`, the policy (`policy.safetensors` for
//! TD3, `policy.json` for the others: an open-loop sequence or a linear feedback law, both
//! [`rl_core::Policy`]s through [`LoadedPolicy`]), `eval.json` (the policy beside doing
//! nothing and random actions on the evaluation's perturbations: `eval.seed` draws the
//! same perturbations for every method, so two run directories with the same `[env]` and
//! `[eval]` are scored on the same draws) and `summary.json` with the [`Budget`] the
//! method spent and what it had access to. One-shot methods add `train.json`, their
//! training record.
//!
//! The model-based open-loop methods choose among their restarts by the figure of merit
//! they optimised (the nominal one for GRAPE, the training ensemble's mean for robust
//! GRAPE), never by the evaluation: no choice sees the test draws.

mod one_shot;
mod open_loop;
mod policy;

use serde::{Deserialize, Serialize};

use crate::error::{ExperimentError, Result};

pub(crate) use one_shot::train_method;
pub use one_shot::{OneShotRecord, train_one_shot};
pub use open_loop::{OpenLoopRecord, optimise_open_loop, optimise_tqa};
pub use policy::{LoadedPolicy, PolicyRecord, SequencePolicy};

/// The method that trains the controller (`[method]`; absent: `td3`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum MethodSection {
    /// LSTM-TD3, the paper's agent: model-free, from the observations and rewards; its
    /// settings are `[agent]` and `[train]`.
    Td3 {},
    /// A causal linear law on the observations trained by antithetic policy gradient from
    /// the environment's observations and rewards alone ([`linear_pg`]); with
    /// `env.action_offset` it learns corrections to that sequence.
    LinearPg(linear_pg::LinearPgParams),
    /// A causal linear feedback law trained by exact gradients through the model on fresh
    /// perturbations ([`qcontrol::feedback_grape`]): model-based, privileged as robust
    /// GRAPE is.
    FeedbackGrape(FeedbackGrapeMethod),
    /// GRAPE on the nominal model: an open-loop sequence.
    Grape(GrapeMethod),
    /// Ensemble-robust GRAPE (sampling-based learning control) at the problem's `d`: an
    /// open-loop sequence.
    RobustGrape(RobustGrapeMethod),
    /// TQA-initialised QAOA (two controls: a cost and a mixer): the best trotterised
    /// annealing ramp of a `dt` scan, optimised by GRAPE on the nominal model.
    Tqa(TqaMethod),
    /// TQA's optimum refined by robust GRAPE on `members` perturbations at the problem's
    /// `d` (robust TQA, the open-loop reference of the QAOA tables).
    RobustTqa(RobustTqaMethod),
}

impl Default for MethodSection {
    fn default() -> Self {
        Self::Td3 {}
    }
}

impl MethodSection {
    /// The kind as written in a file (`"td3"`, `"linear-pg"`, ...).
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Td3 {} => "td3",
            Self::LinearPg(_) => "linear-pg",
            Self::FeedbackGrape(_) => "feedback-grape",
            Self::Grape(_) => "grape",
            Self::RobustGrape(_) => "robust-grape",
            Self::Tqa(_) => "tqa",
            Self::RobustTqa(_) => "robust-tqa",
        }
    }

    /// True for TD3, the default (the table is left out of written configurations).
    pub fn is_td3(&self) -> bool {
        matches!(self, Self::Td3 {})
    }

    /// What the method reads beyond the observations and rewards.
    pub fn access(&self) -> Access {
        match self {
            Self::Td3 {} => Access::default(),
            Self::LinearPg(p) => Access {
                replayed_draws: p.common_draws,
                ..Access::default()
            },
            Self::FeedbackGrape(f) => Access {
                model: true,
                mismatch: f.schedule.is_none() && f.robust_grape.model == DesignModel::Calibrated,
                ..Access::default()
            },
            Self::Grape(GrapeMethod { model, .. })
            | Self::Tqa(TqaMethod { model })
            | Self::RobustGrape(RobustGrapeMethod { model, .. })
            | Self::RobustTqa(RobustTqaMethod { model, .. }) => Access {
                model: true,
                mismatch: *model == DesignModel::Calibrated,
                ..Access::default()
            },
        }
    }

    /// Checks the settings (the method's own checks), with the run seed in place.
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`] naming `method.<field>`.
    pub fn validate(&self, seed: u64) -> Result<()> {
        let named = |e: &dyn std::fmt::Display| {
            ExperimentError::invalid("method", format!("{}: {e}", self.kind()))
        };
        match self {
            Self::Td3 {} => Ok(()),
            Self::LinearPg(p) => {
                let mut p = p.clone();
                p.seed = seed;
                p.check().map(|_| ()).map_err(|e| named(&e))
            }
            Self::FeedbackGrape(f) => {
                f.params(0.0, None).check().map_err(|e| named(&e))?;
                if let Some(Schedule::Durations(d)) = &f.schedule
                    && d.iter().any(|x| !x.is_finite())
                {
                    return Err(ExperimentError::invalid(
                        "method.schedule",
                        "every duration must be finite",
                    ));
                }
                f.robust_grape.validate()
            }
            Self::Grape(g) => open_loop::check_runs(g.runs, g.max_iters),
            Self::RobustGrape(r) => r.validate(),
            Self::RobustTqa(r) => RobustGrapeMethod {
                runs: 1,
                members: r.members,
                max_iters: r.max_iters,
                model: r.model,
            }
            .validate(),
            Self::Tqa(_) => Ok(()),
        }
    }
}

/// The keys a `[method]` table may not hold: the run's `seed` drives every method, and
/// feedback GRAPE takes its strength and shots from `[env]`.
pub(crate) const REFUSED_KEYS: [(&str, &str); 3] = [
    (
        "seed",
        "the experiment's `seed` drives every method: set `seed` at the top of the file",
    ),
    ("delta", "the strength is the problem's: set `env.delta`"),
    ("shots", "the shots are the problem's: set `env.shots`"),
];

/// Refuses a `[method]` table holding one of [`REFUSED_KEYS`], naming it.
pub(crate) fn check_refused_keys(method: &toml::Table) -> Result<()> {
    match REFUSED_KEYS.iter().find(|(k, _)| method.contains_key(*k)) {
        Some((key, why)) => Err(ExperimentError::invalid(format!("method.{key}"), *why)),
        None => Ok(()),
    }
}

/// The sequence a feedback law corrects: durations, or a JSON record that holds them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Schedule {
    /// One duration per step.
    Durations(Vec<f64>),
    /// A `qrl baseline` record (its `controls_of_best`) or a run directory of an open-loop
    /// method (its `policy.json`), relative to the working directory.
    File(std::path::PathBuf),
}

/// Feedback GRAPE's settings (`kind = "feedback-grape"`); defaults as
/// [`qcontrol::FeedbackGrapeParams::default`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeedbackGrapeMethod {
    /// The sequence the law corrects; absent: robust GRAPE's, optimised first with
    /// `robust_grape`'s settings (its cost is counted in the budget).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub schedule: Option<Schedule>,
    /// Adam updates.
    pub iterations: usize,
    /// Fresh perturbations per update.
    pub batch: usize,
    /// Adam's initial step (cosine decay to 0).
    pub learning_rate: f64,
    /// Validation perturbations (the law's own, apart from the evaluation's).
    pub validation: usize,
    /// Validate every this many updates.
    pub validate_every: usize,
    /// Train on exact expectations even when `env.shots` is set.
    pub exact_training: bool,
    /// The robust GRAPE that makes the sequence when `schedule` is absent (with `model =
    /// "calibrated"` the sequence is designed on the true mismatch; the law itself always
    /// trains on the stated model).
    pub robust_grape: RobustGrapeMethod,
}

impl Default for FeedbackGrapeMethod {
    fn default() -> Self {
        let p = qcontrol::FeedbackGrapeParams::default();
        Self {
            schedule: None,
            iterations: p.iterations,
            batch: p.batch,
            learning_rate: p.learning_rate,
            validation: p.validation,
            validate_every: p.validate_every,
            exact_training: false,
            robust_grape: RobustGrapeMethod::default(),
        }
    }
}

impl FeedbackGrapeMethod {
    /// The training settings at strength `delta` with `shots` (from `[env]`).
    pub fn params(&self, delta: f64, shots: Option<u64>) -> qcontrol::FeedbackGrapeParams {
        qcontrol::FeedbackGrapeParams {
            delta,
            iterations: self.iterations,
            batch: self.batch,
            learning_rate: self.learning_rate,
            seed: 0,
            validation: self.validation,
            validate_every: self.validate_every,
            shots: shots.filter(|_| !self.exact_training),
        }
    }
}

/// The model an open-loop method designs on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DesignModel {
    /// The problem's stated model (the default): what a lab knows before calibrating.
    #[default]
    Stated,
    /// The stated model with `env.mismatch`'s fixed values put in (spreads and drift left
    /// out): a perfect calibration, the ceiling of the calibrate-then-optimise route.
    /// Privileged: it reads the mismatch.
    Calibrated,
}

/// GRAPE's settings (`kind = "grape"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GrapeMethod {
    /// Restarts from random initial controls; the best by the nominal figure of merit is
    /// kept (default 20).
    pub runs: usize,
    /// L-BFGS iterations per restart (default 1 000).
    pub max_iters: u64,
    /// The model it designs on (default `"stated"`).
    #[serde(skip_serializing_if = "is_stated")]
    pub model: DesignModel,
}

fn is_stated(m: &DesignModel) -> bool {
    *m == DesignModel::Stated
}

impl Default for GrapeMethod {
    fn default() -> Self {
        Self {
            runs: 20,
            max_iters: qcontrol::GrapeParams::default().max_iters,
            model: DesignModel::Stated,
        }
    }
}

/// TQA's settings (`kind = "tqa"`): the `dt` grid and optimiser of
/// [`qcontrol::TqaParams::default`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TqaMethod {
    /// The model it designs on (default `"stated"`).
    #[serde(skip_serializing_if = "is_stated")]
    pub model: DesignModel,
}

/// Robust TQA's settings (`kind = "robust-tqa"`): robust GRAPE from TQA's optimum.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobustTqaMethod {
    /// Perturbations in the training ensemble, at the problem's `d` (default 24).
    pub members: usize,
    /// L-BFGS iterations of the robust stage (default 1 000).
    pub max_iters: u64,
    /// The model it designs on (default `"stated"`).
    #[serde(skip_serializing_if = "is_stated")]
    pub model: DesignModel,
}

impl Default for RobustTqaMethod {
    fn default() -> Self {
        let r = RobustGrapeMethod::default();
        Self {
            members: r.members,
            max_iters: r.max_iters,
            model: r.model,
        }
    }
}

/// Robust GRAPE's settings (`kind = "robust-grape"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobustGrapeMethod {
    /// Restarts from random initial controls; the best by the training ensemble's mean is
    /// kept (default 20).
    pub runs: usize,
    /// Perturbations in the training ensemble, at the problem's `d` (default 24).
    pub members: usize,
    /// L-BFGS iterations per restart (default 1 000).
    pub max_iters: u64,
    /// The model it designs on (default `"stated"`).
    #[serde(skip_serializing_if = "is_stated")]
    pub model: DesignModel,
}

impl Default for RobustGrapeMethod {
    fn default() -> Self {
        Self {
            runs: 20,
            members: 24,
            max_iters: qcontrol::GrapeParams::default().max_iters,
            model: DesignModel::Stated,
        }
    }
}

impl RobustGrapeMethod {
    fn validate(&self) -> Result<()> {
        open_loop::check_runs(self.runs, self.max_iters)?;
        if !(1..=100_000).contains(&self.members) {
            return Err(ExperimentError::invalid(
                "method.members",
                format!("must be in 1..=100000, got {}", self.members),
            ));
        }
        Ok(())
    }
}

/// What a method read beyond its observations and rewards (all false: observations and
/// rewards only, as on a device).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Access {
    /// The model: the Hamiltonians, the perturbation's distribution and exact gradients.
    pub model: bool,
    /// Ran episodes on a replayed perturbation (a simulator can; a device whose disorder
    /// is new each run cannot).
    pub replayed_draws: bool,
    /// Chose its policy by the privileged metric (the fidelity or approximation ratio).
    pub privileged_selection: bool,
    /// Designed on the true mismatch (a perfect calibration, `model = "calibrated"`).
    #[serde(default)]
    pub mismatch: bool,
}

impl Access {
    /// One phrase: `observations only`, `the model`, ...
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if self.model {
            parts.push("the model and its gradients");
        }
        if self.replayed_draws {
            parts.push("replayed perturbations");
        }
        if self.privileged_selection {
            parts.push("selection by the privileged metric");
        }
        if self.mismatch {
            parts.push("the true mismatch");
        }
        if parts.is_empty() {
            "observations and rewards only".to_owned()
        } else {
            parts.join(", ")
        }
    }
}

/// What a method spent to produce its policy (the evaluation not counted).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Budget {
    /// The method's kind.
    pub method: String,
    /// Training episodes on the environment (0 for the model-based methods).
    pub training_episodes: u64,
    /// Validation episodes (policy selection, learning curves).
    pub validation_episodes: u64,
    /// Measurement shots of the training and validation episodes.
    pub shots: u64,
    /// Circuits run on a device or counted by the simulator's estimates.
    pub circuits: u64,
    /// Evaluations of the model's figure of merit (with gradient), each over every member
    /// of an ensemble (model-based methods).
    pub model_evaluations: u64,
    /// Wall-clock seconds of training.
    pub wall_s: f64,
    /// What it read beyond the observations and rewards.
    pub access: Access,
}
