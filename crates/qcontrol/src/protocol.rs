//! The Tables 1-2 protocol: each method run `R` times from random initial controls.

use rand::RngCore;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rayon::prelude::*;

use crate::ensemble::{Ensemble, Stats};
use crate::grape::{GrapeConfig, OptimResult, grape_ensemble, invalid};
use crate::krotov::{KrotovConfig, krotov};
use crate::problem::ControlProblem;
use crate::sgd::{SgdConfig, sgd};
use crate::{QcontrolError, Result};

/// A sampled training ensemble: `members` perturbations at strength `delta`, drawn with
/// [`crate::sample_perturbations`]`(dim, K, members, seed)` (`K` the problem's control count).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct EnsembleSpec {
    /// Perturbation strength (finite, `>= 0`).
    pub delta: f64,
    /// Number of members (`>= 1`).
    pub members: usize,
    /// Seed of the perturbation stream.
    pub seed: u64,
}

/// A baseline method with its validated configuration.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Method {
    /// GRAPE (exact gradients, L-BFGS) on the nominal problem.
    Grape(GrapeConfig),
    /// Ensemble-robust GRAPE (sampling-based learning control) on one training ensemble
    /// shared by all runs.
    RobustGrape {
        /// The optimiser.
        config: GrapeConfig,
        /// The training ensemble.
        ensemble: EnsembleSpec,
    },
    /// Zhang et al.'s random-direction SGD on the nominal problem.
    Sgd(SgdConfig),
    /// Krotov-style monotone sequential update on the nominal problem (fidelity only).
    Krotov(KrotovConfig),
}

impl Method {
    /// A short name for reports: `grape`, `robust-grape(d=0.5,M=24)`, `sgd`, `krotov`.
    pub fn name(&self) -> String {
        match self {
            Self::Grape(_) => "grape".into(),
            Self::RobustGrape { ensemble, .. } => {
                format!("robust-grape(d={},M={})", ensemble.delta, ensemble.members)
            }
            Self::Sgd(_) => "sgd".into(),
            Self::Krotov(_) => "krotov".into(),
        }
    }
}

/// Unchecked protocol parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ProtocolParams {
    /// Number of independent runs `R` (`>= 1`; default 100 as in the paper).
    pub runs: usize,
    /// Master seed: run `r` draws its initial controls (and SGD directions) from
    /// `ChaCha8Rng::seed_from_u64(seed)` on stream `r`, so results do not depend on the
    /// thread count.
    pub seed: u64,
    /// Perturbation strength of the final open-loop evaluation (finite, `>= 0`); `0`
    /// scores each run by its nominal figure of merit.
    pub eval_delta: f64,
    /// Fresh perturbations of that evaluation (`>= 1`; default 500).
    pub eval_samples: usize,
    /// Seed of the evaluation perturbations (the same set for every run and method, so
    /// comparisons use common random numbers); keep it different from training seeds.
    pub eval_seed: u64,
}

impl Default for ProtocolParams {
    fn default() -> Self {
        Self {
            runs: 100,
            seed: 0,
            eval_delta: 0.0,
            eval_samples: 500,
            eval_seed: 0x5EED_E7A1,
        }
    }
}

/// Validated [`ProtocolParams`].
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
// Deserialising goes through the params and `check()`, so a config is always valid.
#[cfg_attr(
    feature = "serde",
    serde(try_from = "ProtocolParams", into = "ProtocolParams")
)]
pub struct ProtocolConfig {
    params: ProtocolParams,
}

impl ProtocolParams {
    /// Validates every field.
    pub fn check(self) -> Result<ProtocolConfig> {
        if self.runs == 0 {
            return Err(QcontrolError::Empty { what: "runs" });
        }
        if !(self.eval_delta.is_finite() && self.eval_delta >= 0.0) {
            return Err(invalid("eval_delta", self.eval_delta, "finite, >= 0"));
        }
        if self.eval_samples == 0 {
            return Err(QcontrolError::Empty {
                what: "evaluation samples",
            });
        }
        Ok(ProtocolConfig { params: self })
    }
}

impl TryFrom<ProtocolParams> for ProtocolConfig {
    type Error = QcontrolError;
    fn try_from(p: ProtocolParams) -> Result<Self> {
        p.check()
    }
}

impl From<ProtocolConfig> for ProtocolParams {
    fn from(c: ProtocolConfig) -> Self {
        c.params
    }
}

impl ProtocolConfig {
    /// The validated parameters.
    pub fn params(&self) -> &ProtocolParams {
        &self.params
    }
}

/// One run of a method.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct RunOutcome {
    /// Run index `r` (its RNG stream).
    pub run: usize,
    /// The figure of merit the method optimised (mean over its training ensemble).
    pub train_value: f64,
    /// The reported figure: the nominal figure of merit when `eval_delta = 0`, else the
    /// open-loop mean over the fresh perturbations.
    pub value: f64,
    /// The open-loop statistics when `eval_delta > 0`.
    pub open_loop: Option<Stats>,
    /// The optimiser's result (controls, iterations, status).
    pub result: OptimResult,
}

/// Mean and spread of a method over `R` runs (a row of Tables 1-2).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct BaselineReport {
    /// [`Method::name`].
    pub method: String,
    /// `R`.
    pub runs: usize,
    /// The evaluation strength (`0` for nominal scoring).
    pub eval_delta: f64,
    /// Mean of the runs' `value`.
    pub mean: f64,
    /// Population standard deviation of the runs' `value`.
    pub std: f64,
    /// Largest `value`.
    pub best: f64,
    /// Smallest `value`.
    pub worst: f64,
    /// Controls of the best run.
    pub controls_of_best: Vec<f64>,
    /// Runs whose optimiser ended normally ([`crate::OptimStatus::converged`]).
    pub converged: usize,
    /// Every run, in run order.
    pub outcomes: Vec<RunOutcome>,
}

/// Runs `method` `R` times on `problem` from initial controls drawn uniformly in the
/// bounds, in parallel (rayon) but deterministically per run, and summarises them.
pub fn run_baseline(
    problem: &ControlProblem,
    method: &Method,
    protocol: &ProtocolConfig,
) -> Result<BaselineReport> {
    let pp = protocol.params;
    let train = match method {
        Method::RobustGrape { ensemble, .. } => {
            Ensemble::sampled(problem, ensemble.delta, ensemble.members, ensemble.seed)?
        }
        _ => Ensemble::nominal(problem)?,
    };
    // With decoherence, starts spread over the whole box mostly climb onto a plateau near
    // the maximally mixed state (long sequences decohere); each run of an open problem
    // starts from its random controls shrunk to a tenth of the box around its centre, so
    // the search begins among short sequences (closed problems run exactly as before).
    let shrink = problem.is_open();
    let results = (0..pp.runs)
        .into_par_iter()
        .map(|run| {
            let mut rng = ChaCha8Rng::seed_from_u64(pp.seed);
            rng.set_stream(run as u64);
            let mut initial = problem.random_controls(&mut rng);
            if shrink {
                let c = problem.bounds().center();
                initial.iter_mut().for_each(|t| *t = c + 0.1 * (*t - c));
            }
            let mut ens = train.clone();
            match method {
                Method::Grape(c) | Method::RobustGrape { config: c, .. } => {
                    grape_ensemble(&mut ens, &initial, c)
                }
                Method::Sgd(c) => sgd(&mut ens, &initial, c, rng.next_u64()),
                Method::Krotov(c) => krotov(&mut ens, &initial, c).map(|k| k.result),
            }
        })
        .collect::<Result<Vec<_>>>()?;
    // Scoring runs sequentially on one evaluation ensemble: cloning its `eval_samples`
    // diagonalised propagator pairs per run would cost far more memory than the loop
    // costs time.
    let mut eval = if pp.eval_delta > 0.0 {
        Some(Ensemble::sampled(
            problem,
            pp.eval_delta,
            pp.eval_samples,
            pp.eval_seed,
        )?)
    } else {
        None
    };
    let outcomes = results
        .into_iter()
        .enumerate()
        .map(|(run, result)| {
            let (value, open_loop) = match eval.as_mut() {
                Some(e) => {
                    let s = Stats::of(&e.member_values(&result.controls)?)?;
                    (s.mean, Some(s))
                }
                None => (problem.evaluate(&result.controls)?, None),
            };
            Ok(RunOutcome {
                run,
                train_value: result.value,
                value,
                open_loop,
                result,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let values: Vec<f64> = outcomes.iter().map(|o| o.value).collect();
    let stats = Stats::of(&values)?;
    // runs >= 1, so there is a best outcome.
    let best = outcomes
        .iter()
        .max_by(|a, b| a.value.total_cmp(&b.value))
        .ok_or(QcontrolError::Empty { what: "runs" })?;
    Ok(BaselineReport {
        method: method.name(),
        runs: pp.runs,
        eval_delta: pp.eval_delta,
        mean: stats.mean,
        std: stats.std,
        best: stats.max,
        worst: stats.min,
        controls_of_best: best.result.controls.clone(),
        converged: outcomes
            .iter()
            .filter(|o| o.result.status.converged())
            .count(),
        outcomes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grape::GrapeParams;

    #[test]
    fn protocol_params_are_validated() {
        let base = ProtocolParams::default();
        assert!(matches!(
            ProtocolParams { runs: 0, ..base }.check(),
            Err(QcontrolError::Empty { what: "runs" })
        ));
        assert!(matches!(
            ProtocolParams {
                eval_samples: 0,
                ..base
            }
            .check(),
            Err(QcontrolError::Empty { .. })
        ));
        assert!(matches!(
            ProtocolParams {
                eval_delta: -0.1,
                ..base
            }
            .check(),
            Err(QcontrolError::InvalidParameter {
                name: "eval_delta",
                ..
            })
        ));
        // An empty training ensemble is a typed error at run time.
        let p = ControlProblem::single_qubit().unwrap();
        let m = Method::RobustGrape {
            config: GrapeConfig::default(),
            ensemble: EnsembleSpec {
                delta: 0.1,
                members: 0,
                seed: 1,
            },
        };
        let cfg = ProtocolParams { runs: 2, ..base }.check().unwrap();
        assert!(matches!(
            run_baseline(&p, &m, &cfg),
            Err(QcontrolError::Empty { .. })
        ));
    }

    #[test]
    fn reports_are_deterministic_and_consistent() {
        let p = ControlProblem::single_qubit().unwrap();
        let cfg = ProtocolParams {
            runs: 6,
            seed: 3,
            ..Default::default()
        }
        .check()
        .unwrap();
        let m = Method::Grape(
            GrapeParams {
                max_iters: 100,
                ..Default::default()
            }
            .check()
            .unwrap(),
        );
        let a = run_baseline(&p, &m, &cfg).unwrap();
        // A single-threaded pool must give bit-identical results.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let b = pool.install(|| run_baseline(&p, &m, &cfg)).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.outcomes.len(), 6);
        let vals: Vec<f64> = a.outcomes.iter().map(|o| o.value).collect();
        let s = Stats::of(&vals).unwrap();
        assert_eq!((a.mean, a.std, a.best), (s.mean, s.std, s.max));
        let best = a.outcomes.iter().find(|o| o.value == a.best).unwrap();
        assert_eq!(best.result.controls, a.controls_of_best);
        assert!((p.evaluate(&a.controls_of_best).unwrap() - a.best).abs() < 1e-12);
        // Different runs start from different controls.
        assert_ne!(a.outcomes[0].result.controls, a.outcomes[1].result.controls);
        assert!(a.mean > 0.99, "GRAPE mean {}", a.mean);
    }

    #[test]
    fn open_loop_scoring_is_used_when_eval_delta_is_positive() {
        let p = ControlProblem::single_qubit().unwrap();
        let cfg = ProtocolParams {
            runs: 2,
            eval_delta: 0.5,
            eval_samples: 40,
            ..Default::default()
        }
        .check()
        .unwrap();
        let m = Method::Krotov(
            crate::KrotovParams {
                iterations: 20,
                ..Default::default()
            }
            .check()
            .unwrap(),
        );
        let r = run_baseline(&p, &m, &cfg).unwrap();
        for o in &r.outcomes {
            let s = o.open_loop.unwrap();
            assert_eq!(s.n, 40);
            assert_eq!(o.value, s.mean);
            let direct =
                crate::evaluate_open_loop(&p, &o.result.controls, 0.5, 40, cfg.params().eval_seed)
                    .unwrap();
            assert!((direct.mean - s.mean).abs() < 1e-12);
        }
        assert_eq!(r.method, "krotov");
    }

    #[test]
    fn the_protocol_runs_every_method_on_three_controls() {
        let p = crate::problem::fixtures::ghz3();
        let cfg = ProtocolParams {
            runs: 3,
            eval_delta: 0.05,
            eval_samples: 10,
            ..Default::default()
        }
        .check()
        .unwrap();
        let short = GrapeParams {
            max_iters: 50,
            ..Default::default()
        }
        .check()
        .unwrap();
        let methods = [
            Method::Grape(short.clone()),
            Method::RobustGrape {
                config: short,
                ensemble: EnsembleSpec {
                    delta: 0.05,
                    members: 2,
                    seed: 4,
                },
            },
            Method::Sgd(
                crate::SgdParams {
                    iterations: 50,
                    ..Default::default()
                }
                .check()
                .unwrap(),
            ),
            Method::Krotov(
                crate::KrotovParams {
                    iterations: 10,
                    ..Default::default()
                }
                .check()
                .unwrap(),
            ),
        ];
        for m in &methods {
            let r = run_baseline(&p, m, &cfg).unwrap();
            assert_eq!(r.outcomes.len(), 3);
            for o in &r.outcomes {
                // Scored on the same 10 fresh perturbations as evaluate_open_loop draws.
                let direct = crate::evaluate_open_loop(
                    &p,
                    &o.result.controls,
                    0.05,
                    10,
                    cfg.params().eval_seed,
                )
                .unwrap();
                assert!((direct.mean - o.value).abs() < 1e-12, "{}", r.method);
                assert_eq!(o.result.controls.len(), 9);
            }
        }
    }
}
