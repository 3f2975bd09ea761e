//! Policy selection by validation (`train.select_every`): the run's policy is the one that
//! scored best on validation perturbations, by a score computed from observations only.
//!
//! Off-policy agents keep changing their policy to the last update, and the last policy of
//! a short run can be a worse one than an earlier one (Stable-Baselines3's `EvalCallback`
//! keeps the best model for the same reason). Each round runs the current policy without
//! exploration noise on `select_trajectories` perturbations drawn from `select_seed`
//! (apart from training and evaluation) and scores it by `select_by`: the mean return
//! (rewards are functions of the agent's observations, so a lab computes it from its own
//! measurements) or the mean privileged metric (fidelity or approximation ratio: in a lab,
//! a final-state tomography or fidelity estimate of the validation runs). Either way the
//! agent's inputs and rewards stay what they were; the score only picks among its
//! policies. Both means are recorded for every round.
//!
//! The return can disagree with the metric: the paper's state-transfer reward is the
//! distance over the observed coordinates, which is blind at first order to errors in the
//! unobserved ones (one qubit observing `<sx>`, `<sz>`: a policy with a smaller distance
//! can have the lower fidelity).
//!
//! The state (every round so far and the best policy) travels inside the run's checkpoint,
//! so a resumed run selects exactly as an uninterrupted one.

use serde::{Deserialize, Serialize};

use rl_core::Tensors;

use crate::config::{ExperimentConfig, SelectBy};
use crate::error::Result;
use crate::eval;

/// The checkpoint's metadata key of the selection record.
const RECORD_KEY: &str = "selection.record";
/// The checkpoint's prefix of the best policy's tensors.
const POLICY_PREFIX: &str = "selection.policy.";

/// One validation round.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationRound {
    /// Training trajectories done when the policy was scored.
    pub trajectories: usize,
    /// Mean return over the validation trajectories.
    #[serde(with = "rl_core::float")]
    pub mean_return: f64,
    /// Mean of the privileged metric on the same trajectories.
    #[serde(with = "rl_core::float")]
    pub mean_metric: f64,
    /// Measurement shots the round consumed (0 for exact observations).
    pub shots: u64,
}

/// Everything the selection did (`selection.json` in the run directory).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelectionRecord {
    /// What chooses (`"return"` or `"metric"` in the file).
    pub criterion: SelectBy,
    /// Validation trajectories per round.
    pub validation_trajectories: usize,
    /// Seed of the validation perturbations.
    pub seed: u64,
    /// Every round, in order.
    pub rounds: Vec<ValidationRound>,
    /// Index into `rounds` of the chosen policy (`None` before the first round).
    pub best: Option<usize>,
}

impl SelectionRecord {
    /// The chosen round.
    pub fn best_round(&self) -> Option<&ValidationRound> {
        self.best.and_then(|i| self.rounds.get(i))
    }
}

/// The selection's running state: its record and the best policy's tensors.
#[derive(Clone, Debug)]
pub(crate) struct Selector {
    pub(crate) record: SelectionRecord,
    best_policy: Option<Tensors>,
}

impl Selector {
    /// A fresh selection for `config` (`None` when `train.select_every` is 0).
    pub(crate) fn new(config: &ExperimentConfig) -> Option<Self> {
        (config.train.select_every > 0).then(|| Self {
            record: SelectionRecord {
                criterion: config.train.select_by,
                validation_trajectories: config.train.select_trajectories,
                seed: config.train.select_seed,
                rounds: Vec::new(),
                best: None,
            },
            best_policy: None,
        })
    }

    /// The selection saved in a checkpoint, or a fresh one when it holds none (a run that
    /// turned selection on when extended starts selecting from there).
    pub(crate) fn restore(config: &ExperimentConfig, ck: &Tensors) -> Result<Option<Self>> {
        let Some(mut fresh) = Self::new(config) else {
            return Ok(None);
        };
        if ck.metadata().contains_key(RECORD_KEY) {
            fresh.record = ck.json(RECORD_KEY)?;
            let policy = ck.unnest(POLICY_PREFIX);
            if !policy.tensors().is_empty() {
                fresh.best_policy = Some(policy);
            }
        }
        Ok(Some(fresh))
    }

    /// Adds the selection to a checkpoint.
    pub(crate) fn save_into(&self, ck: &mut Tensors) -> Result<()> {
        ck.set_json(RECORD_KEY, &self.record)?;
        if let Some(policy) = &self.best_policy {
            ck.nest(POLICY_PREFIX, policy.clone());
        }
        Ok(())
    }

    /// Whether a round is due after `done` trajectories of a run that is `finished` or not.
    pub(crate) fn due(&self, every: usize, done: usize, finished: bool) -> bool {
        let scored = self.record.rounds.last().map(|r| r.trajectories);
        scored != Some(done) && (finished || done.is_multiple_of(every))
    }

    /// Scores the policy of `policy_tensors` (`td3::Agent::policy_tensors`) after `done`
    /// trajectories and keeps it when it beats every earlier round by the configured
    /// criterion (ties keep the earlier one).
    pub(crate) fn score(
        &mut self,
        policy_tensors: Tensors,
        done: usize,
        env_cfg: &qenv::EnvConfig,
        config: &ExperimentConfig,
    ) -> Result<()> {
        let mut policy = td3::Policy::from_tensors(&policy_tensors)?;
        let report = eval::evaluate(
            &mut policy,
            env_cfg,
            &config.device,
            self.record.validation_trajectories,
            self.record.seed,
            config.eval.batch,
        )?;
        let round = ValidationRound {
            trajectories: done,
            mean_return: report.mean_return,
            mean_metric: report.mean,
            shots: report.shots,
        };
        let score = |r: &ValidationRound| match self.record.criterion {
            SelectBy::Return => r.mean_return,
            SelectBy::Metric => r.mean_metric,
        };
        let better = self
            .record
            .best_round()
            .is_none_or(|b| score(&round) > score(b));
        self.record.rounds.push(round);
        if better {
            self.record.best = Some(self.record.rounds.len() - 1);
            self.best_policy = Some(policy_tensors);
        }
        Ok(())
    }

    /// The chosen policy's tensors (the contents of a policy file).
    pub(crate) fn best_policy(&self) -> Option<&Tensors> {
        self.best_policy.as_ref()
    }
}

impl std::fmt::Display for SelectionRecord {
    /// One line: which round was chosen, of how many, with its score.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.best_round() {
            Some(b) => write!(
                f,
                "the policy after {} trajectories, best {} of {} validation rounds (mean return {:.4}, metric {:.4} over {} trajectories)",
                b.trajectories,
                self.criterion.as_str(),
                self.rounds.len(),
                b.mean_return,
                b.mean_metric,
                self.validation_trajectories
            ),
            None => write!(f, "no validation round yet: the last policy"),
        }
    }
}
