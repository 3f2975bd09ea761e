//! GRAPE: exact gradients + L-BFGS (argmin, More-Thuente line search) under the smooth
//! bound reparametrisation `t = c + r tanh(u)`.

use std::cell::RefCell;

use argmin::core::{CostFunction, Executor, Gradient, State, TerminationReason, TerminationStatus};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;

use crate::ensemble::Ensemble;
use crate::problem::{Bounds, ControlProblem};
use crate::{QcontrolError, Result};

/// How an optimiser run ended.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum OptimStatus {
    /// A convergence criterion was met (gradient or cost tolerance, or the figure of merit
    /// reached `1 - target_tolerance`).
    Converged,
    /// A fixed-budget method (SGD, Krotov) ran all its iterations; it has no
    /// convergence test, so this counts as a normal end.
    Completed,
    /// The iteration budget ran out first: **did not converge**.
    MaxIterations,
    /// The line search could not make progress (typically at an optimum flat to rounding,
    /// sometimes earlier): **did not converge** by the solver's criteria; the best point
    /// seen is returned.
    Stopped {
        /// The optimiser's message.
        reason: String,
    },
}

impl OptimStatus {
    /// Whether the run ended normally: [`OptimStatus::Converged`] or
    /// [`OptimStatus::Completed`].
    pub fn converged(&self) -> bool {
        matches!(self, Self::Converged | Self::Completed)
    }
}

/// The outcome of one optimiser run.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct OptimResult {
    /// The best controls found (inside the bounds).
    pub controls: Vec<f64>,
    /// The optimised figure of merit at `controls` (mean over the training ensemble).
    pub value: f64,
    /// Optimiser iterations.
    pub iterations: u64,
    /// Objective (or objective + gradient) evaluations.
    pub evaluations: u64,
    /// How it ended.
    pub status: OptimStatus,
}

/// Unchecked GRAPE hyperparameters; [`GrapeParams::check`] gives a [`GrapeConfig`].
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct GrapeParams {
    /// Maximum L-BFGS iterations (`>= 1`).
    pub max_iters: u64,
    /// L-BFGS memory (`>= 1`).
    pub memory: usize,
    /// Stop when `||grad_u|| < grad_tolerance` (finite, `> 0`).
    pub grad_tolerance: f64,
    /// Stop when the cost changes by less than this between iterations (finite, `> 0`).
    pub cost_tolerance: f64,
    /// Stop when the figure of merit reaches `1 - target_tolerance` (finite, `>= 0`).
    pub target_tolerance: f64,
}

impl Default for GrapeParams {
    fn default() -> Self {
        Self {
            max_iters: 1000,
            memory: 10,
            grad_tolerance: 1e-9,
            cost_tolerance: 1e-14,
            target_tolerance: 1e-12,
        }
    }
}

/// Validated [`GrapeParams`] (the default holds the default parameters, which are valid).
#[derive(Clone, Debug, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
// Deserialising goes through the params and `check()`, so a config is always valid.
#[cfg_attr(
    feature = "serde",
    serde(try_from = "GrapeParams", into = "GrapeParams")
)]
pub struct GrapeConfig {
    pub(crate) params: GrapeParams,
}

impl GrapeParams {
    /// Validates every field.
    pub fn check(self) -> Result<GrapeConfig> {
        if self.max_iters == 0 {
            return Err(invalid("max_iters", 0.0, ">= 1"));
        }
        if self.memory == 0 {
            return Err(invalid("memory", 0.0, ">= 1"));
        }
        if !(self.grad_tolerance.is_finite() && self.grad_tolerance > 0.0) {
            return Err(invalid(
                "grad_tolerance",
                self.grad_tolerance,
                "finite, > 0",
            ));
        }
        if !(self.cost_tolerance.is_finite() && self.cost_tolerance > 0.0) {
            return Err(invalid(
                "cost_tolerance",
                self.cost_tolerance,
                "finite, > 0",
            ));
        }
        if !(self.target_tolerance.is_finite() && self.target_tolerance >= 0.0) {
            return Err(invalid(
                "target_tolerance",
                self.target_tolerance,
                "finite, >= 0",
            ));
        }
        Ok(GrapeConfig { params: self })
    }
}

impl TryFrom<GrapeParams> for GrapeConfig {
    type Error = QcontrolError;
    fn try_from(p: GrapeParams) -> Result<Self> {
        p.check()
    }
}

impl From<GrapeConfig> for GrapeParams {
    fn from(c: GrapeConfig) -> Self {
        c.params
    }
}

impl GrapeConfig {
    /// The validated parameters.
    pub fn params(&self) -> &GrapeParams {
        &self.params
    }
}

pub(crate) fn invalid(name: &'static str, value: f64, expected: &'static str) -> QcontrolError {
    QcontrolError::InvalidParameter {
        name,
        value,
        expected,
    }
}

/// `t = c + r tanh(u)`: the map from the unconstrained L-BFGS variables to durations in
/// `[low, high]` (the open interval in exact arithmetic; `tanh` rounds to 1 for large `u`).
#[derive(Clone, Copy, Debug)]
struct TanhMap {
    c: f64,
    r: f64,
    bounds: Bounds,
}

impl TanhMap {
    fn new(b: Bounds) -> Self {
        Self {
            c: b.center(),
            r: b.radius(),
            bounds: b,
        }
    }
    fn to_t(self, u: f64) -> f64 {
        // The clamp only removes a possible last-ulp overshoot of `c + r` at saturation,
        // so results can be fed back as starting points.
        self.bounds.clamp(self.c + self.r * u.tanh())
    }
    /// `dt/du = r (1 - tanh^2 u)`.
    fn dt_du(self, u: f64) -> f64 {
        let th = u.tanh();
        self.r * (1.0 - th * th)
    }
    /// `u = atanh((t - c)/r)`, with `|x|` capped just below 1 so a start on a bound maps to
    /// a large finite `u` (|u| ~ 7.6) instead of infinity.
    fn to_u(self, t: f64) -> f64 {
        let x = ((t - self.c) / self.r).clamp(-1.0 + 1e-6, 1.0 - 1e-6);
        x.atanh()
    }
}

#[derive(Debug, Default)]
struct Cache {
    u: Vec<f64>,
    cost: f64,
    grad_u: Vec<f64>,
    grad_t: Vec<f64>,
    t: Vec<f64>,
    best_cost: f64,
    best_t: Vec<f64>,
    evaluations: u64,
    error: Option<QcontrolError>,
}

/// argmin's view of GRAPE: minimise `-J(t(u))`. argmin asks for cost and gradient
/// separately with `&self`, so one evaluation computes both and caches them.
struct Problem<'a> {
    ens: RefCell<&'a mut Ensemble>,
    map: TanhMap,
    cache: RefCell<Cache>,
}

impl Problem<'_> {
    fn eval(&self, u: &[f64]) -> std::result::Result<(), argmin::core::Error> {
        let mut cache = self.cache.borrow_mut();
        if cache.evaluations > 0 && cache.u == u {
            return Ok(());
        }
        let c = &mut *cache;
        c.t.clear();
        c.t.extend(u.iter().map(|&x| self.map.to_t(x)));
        c.grad_t.resize(u.len(), 0.0);
        let res = self
            .ens
            .borrow_mut()
            .value_and_gradient(&c.t, &mut c.grad_t);
        let value = match res {
            Ok(v) => v,
            Err(e) => {
                let msg = e.to_string();
                c.error = Some(e);
                return Err(argmin::core::Error::msg(msg));
            }
        };
        c.evaluations += 1;
        c.u.clear();
        c.u.extend_from_slice(u);
        c.cost = -value;
        c.grad_u.clear();
        c.grad_u.extend(
            u.iter()
                .zip(&c.grad_t)
                .map(|(&x, &g)| -g * self.map.dt_du(x)),
        );
        if c.evaluations == 1 || c.cost < c.best_cost {
            c.best_cost = c.cost;
            c.best_t.clone_from(&c.t);
        }
        Ok(())
    }
}

/// argmin takes the problem by value; this handle lets the caller keep the cache (and
/// the best point) even when the run ends in an error.
struct ByRef<'p, 'a> {
    inner: &'p Problem<'a>,
}

impl CostFunction for ByRef<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, u: &Vec<f64>) -> std::result::Result<f64, argmin::core::Error> {
        self.inner.eval(u)?;
        Ok(self.inner.cache.borrow().cost)
    }
}

impl Gradient for ByRef<'_, '_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, u: &Vec<f64>) -> std::result::Result<Vec<f64>, argmin::core::Error> {
        self.inner.eval(u)?;
        Ok(self.inner.cache.borrow().grad_u.clone())
    }
}

/// GRAPE on the nominal problem from `initial` (inside the bounds).
pub fn grape(
    problem: &ControlProblem,
    initial: &[f64],
    config: &GrapeConfig,
) -> Result<OptimResult> {
    grape_ensemble(&mut Ensemble::nominal(problem)?, initial, config)
}

/// GRAPE on the mean figure of merit of `ensemble` (sampling-based robust control when
/// the ensemble holds sampled perturbations), from `initial` (inside the bounds).
pub fn grape_ensemble(
    ensemble: &mut Ensemble,
    initial: &[f64],
    config: &GrapeConfig,
) -> Result<OptimResult> {
    let problem = ensemble.problem().clone();
    problem.check_initial_controls(initial)?;
    let p = &config.params;
    let map = TanhMap::new(problem.bounds());
    let u0: Vec<f64> = initial.iter().map(|&t| map.to_u(t)).collect();
    let prob = Problem {
        ens: RefCell::new(ensemble),
        map,
        cache: RefCell::new(Cache::default()),
    };
    // Evaluate the start first, so that typed errors surface as themselves and the
    // "best seen" point always exists.
    if prob.eval(&u0).is_err() {
        return Err(take_error(&prob));
    }
    let solver = LBFGS::new(MoreThuenteLineSearch::new(), p.memory)
        .with_tolerance_grad(p.grad_tolerance)
        .and_then(|s| s.with_tolerance_cost(p.cost_tolerance))
        .map_err(|e| QcontrolError::Optimizer {
            reason: e.to_string(),
        })?;
    let target = -(1.0 - p.target_tolerance);
    let run = Executor::new(ByRef { inner: &prob }, solver)
        .configure(|s| s.param(u0).max_iters(p.max_iters).target_cost(target))
        .run();
    let (status, iterations) = match run {
        Ok(res) => {
            let st = res.state();
            let status = match st.get_termination_status() {
                TerminationStatus::Terminated(TerminationReason::MaxItersReached) => {
                    OptimStatus::MaxIterations
                }
                TerminationStatus::Terminated(
                    TerminationReason::SolverConverged | TerminationReason::TargetCostReached,
                ) => OptimStatus::Converged,
                other => OptimStatus::Stopped {
                    reason: other.to_string(),
                },
            };
            (status, st.get_iter())
        }
        Err(e) => {
            if prob.cache.borrow().error.is_some() {
                return Err(take_error(&prob));
            }
            (
                OptimStatus::Stopped {
                    reason: e.to_string(),
                },
                0,
            )
        }
    };
    let cache = prob.cache.into_inner();
    Ok(OptimResult {
        controls: cache.best_t,
        value: -cache.best_cost,
        iterations,
        evaluations: cache.evaluations,
        status,
    })
}

/// The clairvoyant open-loop benchmark at strength `delta`: for each of `n` perturbations
/// drawn as [`crate::evaluate_open_loop`] draws them (`ChaCha8Rng::seed_from_u64(seed)`,
/// so the same `seed` gives the same perturbations), GRAPE on that one perturbed system
/// from each of `starts`, as if the perturbation were known, keeping the best; returns the
/// statistics of the `n` optimised figures of merit.
///
/// Once `H~` is known the dynamics are deterministic, so no controller, open or closed
/// loop, can do better on that perturbation than its best open-loop sequence: the
/// per-perturbation optimum bounds every causal policy (the RL agents included) from
/// above, and its gap to the ensemble-robust open-loop optimum is all that feedback can
/// gain. L-BFGS finds local optima near the starts, so the returned values estimate that
/// bound from below (exactly where one of the local optima is the global one): pass the
/// robust optimum and a few more starts. Runs in parallel over perturbations with rayon,
/// deterministically.
///
/// With decoherence each member is the perturbed open system: its optimum is a ceiling
/// below 1 (the controls cannot undo relaxation and dephasing), and it still bounds every
/// causal controller because the density matrix evolves deterministically under the
/// known model (observing expectation values has no back-action here). Start from short
/// controls on open problems (crate docs, "The open landscape").
pub fn clairvoyant_open_loop(
    problem: &ControlProblem,
    starts: &[Vec<f64>],
    delta: f64,
    n: usize,
    seed: u64,
    config: &GrapeConfig,
) -> Result<crate::Stats> {
    use rayon::prelude::*;
    if n == 0 {
        return Err(QcontrolError::Empty {
            what: "evaluation samples",
        });
    }
    if starts.is_empty() {
        return Err(QcontrolError::Empty {
            what: "clairvoyant starts",
        });
    }
    for start in starts {
        problem.check_initial_controls(start)?;
    }
    let perturbations = crate::sample_perturbations(problem.dim(), problem.n_controls(), n, seed)?;
    let values = perturbations
        .par_iter()
        .map(|pp| {
            let mut member =
                Ensemble::from_perturbations(problem, delta, std::slice::from_ref(pp))?;
            starts.iter().try_fold(f64::NEG_INFINITY, |best, start| {
                Ok(best.max(grape_ensemble(&mut member, start, config)?.value))
            })
        })
        .collect::<Result<Vec<f64>>>()?;
    crate::Stats::of(&values)
}

fn take_error(prob: &Problem<'_>) -> QcontrolError {
    prob.cache
        .borrow_mut()
        .error
        .take()
        .unwrap_or(QcontrolError::NonFiniteValue)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ensemble::evaluate_open_loop;
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::SeedableRng;

    #[test]
    fn params_are_validated_field_by_field() {
        let bad = |f: fn(&mut GrapeParams), name: &str| {
            let mut p = GrapeParams::default();
            f(&mut p);
            match p.check() {
                Err(QcontrolError::InvalidParameter { name: n, .. }) => assert_eq!(n, name),
                other => panic!("expected InvalidParameter({name}), got {other:?}"),
            }
        };
        bad(|p| p.max_iters = 0, "max_iters");
        bad(|p| p.memory = 0, "memory");
        bad(|p| p.grad_tolerance = f64::NAN, "grad_tolerance");
        bad(|p| p.cost_tolerance = 0.0, "cost_tolerance");
        bad(|p| p.target_tolerance = -1.0, "target_tolerance");
        assert!(GrapeParams::default().check().is_ok());
        // The conversions serde uses (`try_from`/`into`) validate and round-trip.
        let cfg = GrapeConfig::try_from(GrapeParams::default()).unwrap();
        assert_eq!(GrapeParams::from(cfg), GrapeParams::default());
        assert!(
            GrapeConfig::try_from(GrapeParams {
                memory: 0,
                ..GrapeParams::default()
            })
            .is_err()
        );
    }

    #[test]
    fn tanh_map_round_trips_and_stays_inside() {
        let m = TanhMap::new(Bounds::default());
        for t in [-4.9, -1.0, 0.0, 2.5, 4.99] {
            assert!((m.to_t(m.to_u(t)) - t).abs() < 1e-9);
        }
        let u = m.to_u(5.0);
        assert!(u.is_finite() && m.to_t(u) <= 5.0 && m.to_t(40.0) <= 5.0);
        // dt/du against a central difference.
        let (u, h) = (0.7, 1e-6);
        let fd = (m.to_t(u + h) - m.to_t(u - h)) / (2.0 * h);
        assert!((fd - m.dt_du(u)).abs() < 1e-8);
    }

    #[test]
    fn grape_reaches_high_fidelity_on_the_single_qubit_preset() {
        let p = ControlProblem::single_qubit().unwrap();
        let cfg = GrapeConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..3 {
            let c0 = p.random_controls(&mut rng);
            let f0 = p.evaluate(&c0).unwrap();
            let r = grape(&p, &c0, &cfg).unwrap();
            // The reported value is the real fidelity of the returned controls.
            assert!((p.evaluate(&r.controls).unwrap() - r.value).abs() < 1e-12);
            assert!(
                r.value > 0.999,
                "F = {} from F0 = {f0} ({:?})",
                r.value,
                r.status
            );
            assert!(r.controls.iter().all(|t| (-5.0..=5.0).contains(t)));
        }
    }

    #[test]
    fn clairvoyant_control_recovers_what_no_open_loop_sequence_can() {
        // 1 qubit at d = 0.5: the nominal optimum loses fidelity on fresh perturbations
        // (robust GRAPE itself only reaches 0.958 there, docs/results.md), but each known
        // perturbed system is still controllable in 20 steps, so re-optimising per
        // perturbation gets back to F ~ 1.
        let p = ControlProblem::single_qubit().unwrap();
        let cfg = GrapeConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let nominal = grape(&p, &p.random_controls(&mut rng), &cfg).unwrap();
        let open = evaluate_open_loop(&p, &nominal.controls, 0.5, 6, 11).unwrap();
        let start = vec![nominal.controls.clone()];
        let clair = clairvoyant_open_loop(&p, &start, 0.5, 6, 11, &cfg).unwrap();
        assert!(open.mean < 0.99, "open loop {open:?}");
        assert!(clair.min > 0.999, "clairvoyant {clair:?}");
        assert_eq!(clair.n, 6);
        // The same seed is the same perturbations: L-BFGS keeps the best point seen, its
        // start included, so each member can only gain on the open-loop value.
        let clair_one_iter = clairvoyant_open_loop(
            &p,
            &start,
            0.5,
            6,
            11,
            &GrapeParams {
                max_iters: 1,
                ..GrapeParams::default()
            }
            .check()
            .unwrap(),
        )
        .unwrap();
        assert!(clair_one_iter.min >= open.min - 1e-12);
        assert!(clair_one_iter.mean >= open.mean - 1e-12);
        // At d = 0 every member is the nominal problem, already at its optimum.
        let d0 = clairvoyant_open_loop(&p, &start, 0.0, 3, 11, &cfg).unwrap();
        assert!((d0.mean - nominal.value).abs() < 1e-6 && d0.std < 1e-6);
        assert!(matches!(
            clairvoyant_open_loop(&p, &start, 0.5, 0, 11, &cfg),
            Err(QcontrolError::Empty { .. })
        ));
        assert!(matches!(
            clairvoyant_open_loop(&p, &[], 0.5, 2, 11, &cfg),
            Err(QcontrolError::Empty { .. })
        ));
        assert!(clairvoyant_open_loop(&p, &start, -1.0, 2, 11, &cfg).is_err());
        // More starts can only help: the best over starts is kept per perturbation.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let two = vec![nominal.controls.clone(), p.random_controls(&mut rng)];
        let one_iter = GrapeParams {
            max_iters: 1,
            ..GrapeParams::default()
        }
        .check()
        .unwrap();
        let a = clairvoyant_open_loop(&p, &two[..1], 0.5, 6, 11, &one_iter).unwrap();
        let b = clairvoyant_open_loop(&p, &two, 0.5, 6, 11, &one_iter).unwrap();
        assert!(b.mean >= a.mean - 1e-12 && b.min >= a.min - 1e-12);
    }

    #[test]
    fn bad_initial_controls_are_typed_errors() {
        let p = ControlProblem::single_qubit().unwrap();
        let cfg = GrapeConfig::default();
        assert!(matches!(
            grape(&p, &[0.0; 19], &cfg),
            Err(QcontrolError::WrongControlCount { .. })
        ));
        let mut c = vec![0.0; 20];
        c[0] = f64::INFINITY;
        assert!(matches!(
            grape(&p, &c, &cfg),
            Err(QcontrolError::NonFiniteControl { index: 0, .. })
        ));
        c[0] = -7.0;
        assert!(matches!(
            grape(&p, &c, &cfg),
            Err(QcontrolError::ControlOutOfBounds { index: 0, .. })
        ));
    }

    #[test]
    fn a_tiny_budget_reports_did_not_converge() {
        let p = ControlProblem::single_qubit().unwrap();
        let cfg = GrapeParams {
            max_iters: 1,
            ..GrapeParams::default()
        }
        .check()
        .unwrap();
        let c0 = p.random_controls(&mut ChaCha8Rng::seed_from_u64(3));
        let r = grape(&p, &c0, &cfg).unwrap();
        assert_eq!(r.status, OptimStatus::MaxIterations);
        assert!(!r.status.converged());
        assert!(r.value >= p.evaluate(&c0).unwrap());
    }

    #[test]
    fn ensemble_robust_grape_beats_nominal_grape_on_fresh_perturbations() {
        // Field notes (NumPy/SciPy): at d = 0.5, robust 0.840 vs nominal 0.485 on 500
        // fresh perturbations. Here: 16 training members (seed 100), 200 fresh test
        // perturbations (seed 200), same start (seed 5).
        let p = ControlProblem::single_qubit().unwrap();
        let cfg = GrapeConfig::default();
        let c0 = p.random_controls(&mut ChaCha8Rng::seed_from_u64(5));
        let nominal = grape(&p, &c0, &cfg).unwrap();
        let mut ens = Ensemble::sampled(&p, 0.5, 16, 100).unwrap();
        let robust = grape_ensemble(&mut ens, &c0, &cfg).unwrap();
        let test_nom = evaluate_open_loop(&p, &nominal.controls, 0.5, 200, 200).unwrap();
        let test_rob = evaluate_open_loop(&p, &robust.controls, 0.5, 200, 200).unwrap();
        assert!(
            test_rob.mean > test_nom.mean + 0.1,
            "robust {} vs nominal {}",
            test_rob.mean,
            test_nom.mean
        );
    }

    #[test]
    fn grape_prepares_ghz_with_three_controls() {
        // The 3-control GHZ problem of the `ghz3` preset (9 steps in [-2, 2]). F = 1 is reachable (an
        // independent SciPy L-BFGS-B multistart, tests/reference/ghz3_reference.py,
        // finds it from 12 of 60 starts, at durations of +-pi/2, +-pi/4 and free ones),
        // but the landscape has local optima (0.878 among them): `cargo run --example ghz3_grape -- 60` lists the seeded starts,
        // of which seeds 14 and 52 reach F > 1 - 1e-12 here. Best of the first 16:
        let p = crate::problem::fixtures::ghz3();
        let cfg = GrapeConfig::default();
        let mut best = 0.0f64;
        for seed in 0..16 {
            let c0 = p.random_controls(&mut ChaCha8Rng::seed_from_u64(seed));
            let r = grape(&p, &c0, &cfg).unwrap();
            assert!((p.evaluate(&r.controls).unwrap() - r.value).abs() < 1e-12);
            assert!(r.value >= p.evaluate(&c0).unwrap());
            assert!(r.controls.iter().all(|t| (-2.0..=2.0).contains(t)));
            best = best.max(r.value);
        }
        assert!(best > 1.0 - 1e-9, "best GHZ fidelity {best}");
        // The clairvoyant ceiling works for K = 3 too: it never loses on its start, and
        // re-optimising each known perturbation (d = 0.05) recovers most of what the
        // nominal optimum loses (measured: open loop 0.960, clairvoyant 0.990 on these 3).
        let c0 = p.random_controls(&mut ChaCha8Rng::seed_from_u64(14));
        let start = grape(&p, &c0, &cfg).unwrap().controls;
        let open = evaluate_open_loop(&p, &start, 0.05, 3, 9).unwrap();
        let clair = clairvoyant_open_loop(&p, &[start], 0.05, 3, 9, &cfg).unwrap();
        assert!(
            clair.min >= open.min - 1e-12 && clair.mean > open.mean + 0.02,
            "{open:?} {clair:?}"
        );
    }
}
