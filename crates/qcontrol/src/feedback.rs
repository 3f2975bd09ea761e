//! Feedback GRAPE: a causal linear feedback law on measured Pauli expectations, trained
//! with exact gradients through the model over fresh perturbations.
//!
//! Robust GRAPE finds one duration sequence for every perturbation; a controller that
//! observes the system can correct it as the trajectory goes. This module trains the
//! simplest such controller, linear in everything observed so far,
//!
//! ```text
//! a_t = clip(c_t + b_t + sum_{s<t} W_t[s] . o_s, low, high),   t = 1..T,
//! ```
//!
//! (`c` a given sequence, e.g. robust GRAPE's, `o_s` the expectations of the observables
//! after step `s`), by Adam on the mean figure of merit of batches of fresh
//! perturbations, in the spirit of feedback GRAPE (Porotti, Peano and Marquardt). It
//! knows the model and the perturbation distribution, as robust GRAPE does: it is a
//! model-based reference for what feedback from those observables can add, not an agent.
//!
//! **Gradient.** With `dJ = 2 Re <g_t|d psi_t>` defining the co-state `g_t`, the final
//! one is `g_T = <psi_f|psi_T> |psi_f>` (fidelity) or `-(1/(E_max - E_min)) H |psi_T>`
//! (approximation ratio). Going back, step `t` (`psi_t = U_t psi_{t-1}`,
//! `U_t = exp(-i a_t H_t)`) first collects what its observations fed forward,
//! `g_t += sum_j obar_{t,j} O_j |psi_t>`, then gives `abar_t = 2 Im <g_t|H_t|psi_t>`, which
//! reaches the law's parameters (`bbar_t = abar_t`, `Wbar_t[s] = abar_t o_s`, unless the
//! clip is active) and the earlier observations (`obar_s += abar_t W_t[s]`), and
//! `g_{t-1} = U_t^dagger g_t`. Checked against central finite differences in the tests.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use qsim::{C64, Hamiltonian, PauliString, PauliSum, StateVector};

use rayon::prelude::*;

use crate::ensemble::{Ensemble, Perturbation, braket, sample_perturbations};
use crate::grape::invalid;
use crate::problem::{Bounds, ControlProblem, Objective};
use crate::{QcontrolError, Result};

/// Offset of the validation perturbations' seed from the training seed, so the two
/// streams never coincide.
const VALIDATION_SEED_OFFSET: u64 = 0x005e_ed0f_7a11_da7e;

/// A causal linear feedback law `a_t = clip(c_t + b_t + W_t . (o_1, ..., o_{t-1}))`.
///
/// `W_t` has `m (t - 1)` entries for `m` observables: the observations after the steps
/// before `t`, oldest first. Zero `b` and `W` play the sequence `c`.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct LinearFeedback {
    schedule: Vec<f64>,
    bias: Vec<f64>,
    weights: Vec<Vec<f64>>,
    n_observables: usize,
    bounds: Bounds,
}

impl LinearFeedback {
    /// The law that plays `schedule` whatever it observes (zero offsets and weights), for
    /// `n_observables` observables, within `bounds`.
    ///
    /// Fails with [`QcontrolError::Empty`] for an empty schedule and
    /// [`QcontrolError::NonFiniteControl`] for a non-finite entry.
    pub fn open_loop(schedule: &[f64], n_observables: usize, bounds: Bounds) -> Result<Self> {
        if schedule.is_empty() {
            return Err(QcontrolError::Empty { what: "schedule" });
        }
        if let Some((index, &value)) = schedule.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(QcontrolError::NonFiniteControl { index, value });
        }
        let steps = schedule.len();
        Ok(Self {
            schedule: schedule.to_vec(),
            bias: vec![0.0; steps],
            weights: (0..steps).map(|t| vec![0.0; n_observables * t]).collect(),
            n_observables,
            bounds,
        })
    }

    /// Number of steps `T`.
    pub fn steps(&self) -> usize {
        self.schedule.len()
    }

    /// Number of observables `m` per observation.
    pub fn n_observables(&self) -> usize {
        self.n_observables
    }

    /// The sequence `c` the law corrects.
    pub fn schedule(&self) -> &[f64] {
        &self.schedule
    }

    /// The offsets `b_t`.
    pub fn bias(&self) -> &[f64] {
        &self.bias
    }

    /// The weights `W_t`, `m (t - 1)` entries for step `t` (index `t - 1`).
    pub fn weights(&self) -> &[Vec<f64>] {
        &self.weights
    }

    /// Number of trained parameters, `T + m T (T - 1) / 2`.
    pub fn n_parameters(&self) -> usize {
        self.bias.len() + self.weights.iter().map(Vec::len).sum::<usize>()
    }

    /// The unclipped duration of step `t + 1` (`t` counts from 0) after `history`.
    fn unclipped(&self, t: usize, history: &[f64]) -> f64 {
        self.schedule[t]
            + self.bias[t]
            + self.weights[t]
                .iter()
                .zip(history)
                .map(|(w, o)| w * o)
                .sum::<f64>()
    }

    /// The duration of step `t + 1` (`t` counts from 0) given `history`, the
    /// observations after steps `1..=t`, oldest first (`m t` numbers).
    ///
    /// Fails with [`QcontrolError::WrongControlCount`] for `t >= T` or a history of
    /// another length, and [`QcontrolError::NonFiniteControl`] for a non-finite
    /// observation.
    pub fn action(&self, t: usize, history: &[f64]) -> Result<f64> {
        if t >= self.steps() {
            return Err(QcontrolError::WrongControlCount {
                expected: self.steps(),
                found: t + 1,
            });
        }
        if history.len() != self.n_observables * t {
            return Err(QcontrolError::WrongControlCount {
                expected: self.n_observables * t,
                found: history.len(),
            });
        }
        if let Some((index, &value)) = history.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(QcontrolError::NonFiniteControl { index, value });
        }
        Ok(self.bounds.clamp(self.unclipped(t, history)))
    }

    /// Adds `step` times `dir` to the parameters, in the order `b`, then `W_1, ..., W_T`.
    fn add_scaled(&mut self, dir: &[f64], step: f64) {
        let (db, dw) = dir.split_at(self.bias.len());
        for (b, d) in self.bias.iter_mut().zip(db) {
            *b += step * d;
        }
        let mut rest = dw;
        for w in &mut self.weights {
            let (dwt, tail) = rest.split_at(w.len());
            for (x, d) in w.iter_mut().zip(dwt) {
                *x += step * d;
            }
            rest = tail;
        }
    }
}

/// Unchecked feedback GRAPE settings (defaults: those of the GHZ reference in the
/// repository's results).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct FeedbackGrapeParams {
    /// Perturbation strength `delta` of the training and validation draws (finite, `>= 0`).
    pub delta: f64,
    /// Adam updates (`>= 1`; default 3 000).
    pub iterations: usize,
    /// Fresh perturbations per update (`>= 1`; default 256).
    pub batch: usize,
    /// Adam's initial step, decayed to 0 by a cosine (finite, `> 0`; default 4e-3).
    pub learning_rate: f64,
    /// Seed of the training draws; the validation draws use a stream derived from it.
    pub seed: u64,
    /// Validation perturbations, fixed for the run (`>= 1`; default 1 000).
    pub validation: usize,
    /// Validate every this many updates, and after the last (`>= 1`; default 100).
    pub validate_every: usize,
    /// Train and validate with the law reading shot-noisy observations ([`ShotNoise`]),
    /// this many shots per expectation (`>= 1`); `None` (default): exact expectations.
    #[cfg_attr(feature = "serde", serde(default))]
    pub shots: Option<u64>,
}

impl Default for FeedbackGrapeParams {
    fn default() -> Self {
        Self {
            delta: 0.05,
            iterations: 3000,
            batch: 256,
            learning_rate: 4e-3,
            seed: 1,
            validation: 1000,
            validate_every: 100,
            shots: None,
        }
    }
}

impl FeedbackGrapeParams {
    /// Validates every field.
    pub fn check(self) -> Result<FeedbackGrapeConfig> {
        if !(self.delta.is_finite() && self.delta >= 0.0) {
            return Err(invalid("delta", self.delta, "finite, >= 0"));
        }
        for (name, v) in [
            ("iterations", self.iterations),
            ("batch", self.batch),
            ("validation", self.validation),
            ("validate_every", self.validate_every),
        ] {
            if v == 0 {
                return Err(invalid(name, 0.0, ">= 1"));
            }
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(invalid("learning_rate", self.learning_rate, "finite, > 0"));
        }
        if self.shots == Some(0) {
            return Err(invalid("shots", 0.0, ">= 1"));
        }
        Ok(FeedbackGrapeConfig { params: self })
    }
}

/// Validated [`FeedbackGrapeParams`].
#[derive(Clone, Debug, PartialEq)]
pub struct FeedbackGrapeConfig {
    params: FeedbackGrapeParams,
}

impl FeedbackGrapeConfig {
    /// The checked settings.
    pub fn params(&self) -> &FeedbackGrapeParams {
        &self.params
    }
}

/// One point of the validation curve.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ValidationPoint {
    /// Updates done.
    pub iteration: usize,
    /// Training trajectories simulated so far (`iteration * batch`).
    pub trajectories: usize,
    /// Mean figure of merit of the law on the validation perturbations.
    pub value: f64,
}

/// What [`feedback_grape`] returns.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct FeedbackGrapeResult {
    /// The trained law (the last iterate).
    pub law: LinearFeedback,
    /// The validation curve; its first point is the schedule alone.
    pub curve: Vec<ValidationPoint>,
}

/// Buffers of one trajectory's forward pass and its co-state.
struct Trace {
    /// `states[t]`: the state after `t` steps.
    states: Vec<StateVector>,
    /// The observations after steps `1..=T`, `m` each, oldest first.
    obs: Vec<f64>,
    /// Whether step `t`'s duration is inside the bounds (so it has a gradient).
    active: Vec<bool>,
    /// The durations played.
    actions: Vec<f64>,
    /// `dJ/do` for every observation.
    obar: Vec<f64>,
    /// `d o_seen / d o` for every observation: 1 without shot noise.
    dfac: Vec<f64>,
    /// The co-state `g_t`.
    g: Vec<C64>,
    /// Scratch for `O psi` and `H psi`.
    scratch: Vec<C64>,
}

impl Trace {
    fn new(problem: &ControlProblem, m: usize) -> Self {
        let (steps, dim) = (problem.steps(), problem.dim());
        Self {
            states: vec![problem.initial().clone(); steps + 1],
            obs: vec![0.0; m * steps],
            active: vec![false; steps],
            actions: vec![0.0; steps],
            obar: vec![0.0; m * steps],
            dfac: vec![1.0; m * steps],
            g: vec![C64::new(0.0, 0.0); dim],
            scratch: vec![C64::new(0.0, 0.0); dim],
        }
    }
}

/// The observables as Hamiltonians (for `O psi` and `<psi|O|psi>`), checked against the
/// problem's qubit count.
fn observable_operators(
    problem: &ControlProblem,
    observables: &[PauliString],
) -> Result<Vec<Hamiltonian>> {
    if observables.is_empty() {
        return Err(QcontrolError::Empty {
            what: "observables",
        });
    }
    observables
        .iter()
        .map(|p| {
            if p.n_qubits() != problem.n_qubits() {
                return Err(QcontrolError::QubitMismatch {
                    what: "observable",
                    expected: problem.n_qubits(),
                    found: p.n_qubits(),
                });
            }
            let mut sum = PauliSum::new(problem.n_qubits())?;
            sum.push(1.0, p.clone())?;
            Ok(Hamiltonian::pauli_sum(sum))
        })
        .collect()
}

/// Runs `law` on member `m` of `ensemble`, filling `tr`; returns the figure of merit.
fn forward(
    problem: &ControlProblem,
    ensemble: &mut Ensemble,
    m: usize,
    law: &LinearFeedback,
    ops: &[Hamiltonian],
    noise: Option<ShotNoise<'_>>,
    tr: &mut Trace,
) -> Result<f64> {
    let n_obs = ops.len();
    let bounds = law.bounds;
    let per_member = n_obs * law.steps();
    for t in 0..law.steps() {
        let u = law.unclipped(t, &tr.obs[..n_obs * t]);
        let a = bounds.clamp(u);
        tr.active[t] = bounds.low < u && u < bounds.high;
        tr.actions[t] = a;
        let (done, rest) = tr.states.split_at_mut(t + 1);
        rest[0].copy_from(&done[t])?;
        ensemble.apply_step(m, t, a, &mut rest[0])?;
        for (j, op) in ops.iter().enumerate() {
            let i = n_obs * t + j;
            let o = op.expectation(&rest[0])?;
            tr.obs[i] = o;
            if let Some(n) = noise {
                // o + sigma(o) z with sigma^2 = (1 - o^2)/S, the binomial estimate's
                // variance; d/do = 1 + z sigma'(o), sigma' = -o/(S sigma).
                let z = n.z[m * per_member + i];
                let sigma = ((1.0 - o * o).max(0.0) / n.shots).sqrt();
                tr.obs[i] = o + sigma * z;
                tr.dfac[i] = if sigma > 1e-12 {
                    1.0 - z * o / (n.shots * sigma)
                } else {
                    1.0
                };
            }
        }
    }
    let last = &tr.states[law.steps()];
    match problem.objective() {
        Objective::Fidelity { target } => {
            let amp = target.inner(last)?;
            for (g, p) in tr.g.iter_mut().zip(target.amplitudes()) {
                *g = amp * p;
            }
            Ok(amp.norm_sqr())
        }
        Objective::Energy { h } => {
            let b = problem
                .spectrum()
                .ok_or(QcontrolError::FlatSpectrum { energy: 0.0 })?;
            let width = b.max - b.min;
            h.apply_into(last, &mut tr.g)?;
            tr.g.iter_mut().for_each(|g| *g *= -1.0 / width);
            Ok(qsim::approximation_ratio(h.expectation(last)?, b))
        }
    }
}

/// After [`forward`]: adds `dJ/dtheta` of member `m` to `grad` (layout of
/// [`LinearFeedback::add_scaled`]).
fn backward(
    ensemble: &mut Ensemble,
    m: usize,
    law: &LinearFeedback,
    ops: &[Hamiltonian],
    w_offset: &[usize],
    tr: &mut Trace,
    grad: &mut [f64],
) -> Result<()> {
    let n_obs = ops.len();
    let steps = law.steps();
    tr.obar.iter_mut().for_each(|x| *x = 0.0);
    for t in (0..steps).rev() {
        let psi = &tr.states[t + 1];
        // What the observations after this step fed into later durations.
        for (j, op) in ops.iter().enumerate() {
            let ob = tr.obar[n_obs * t + j] * tr.dfac[n_obs * t + j];
            if ob != 0.0 {
                op.apply_into(psi, &mut tr.scratch)?;
                for (g, o) in tr.g.iter_mut().zip(&tr.scratch) {
                    *g += ob * o;
                }
            }
        }
        if tr.active[t] {
            ensemble.apply_hamiltonian(m, t, psi, &mut tr.scratch)?;
            let abar = 2.0 * braket(&tr.g, &tr.scratch).im;
            grad[t] += abar;
            let w = &law.weights[t];
            for (s, (&o, &wv)) in tr.obs[..n_obs * t].iter().zip(w).enumerate() {
                grad[w_offset[t] + s] += abar * o;
                tr.obar[s] += abar * wv;
            }
        }
        if t > 0 {
            // g_{t-1} = U_t^dagger g_t, through a unit vector (qsim propagates states).
            // The buffer moves into the state and back: no allocation per step.
            let norm = tr.g.iter().map(C64::norm_sqr).sum::<f64>().sqrt();
            if norm > 0.0 {
                let mut unit = StateVector::from_amplitudes_normalized(std::mem::take(&mut tr.g))?;
                ensemble.apply_step(m, t, -tr.actions[t], &mut unit)?;
                tr.g = unit.into_amplitudes();
                tr.g.iter_mut().for_each(|g| *g *= norm);
            }
        }
    }
    Ok(())
}

/// Shot noise on the observations a law reads: each expectation `o` is seen as
/// `o + sigma(o) z`, `sigma^2 = (1 - o^2) / shots` (the variance of a `shots`-sample
/// estimate of a Pauli expectation, in the Gaussian approximation), with the standard
/// normal draws `z` given, one per member, step and observable (member by member, then
/// step by step). The gradient follows the noise's dependence on `o`.
#[derive(Clone, Copy, Debug)]
pub struct ShotNoise<'a> {
    /// Shots per expectation (finite, `>= 1`).
    pub shots: f64,
    /// The draws `z`.
    pub z: &'a [f64],
}

/// The mean figure of merit of `law` over the members of `ensemble` (its observations
/// seen through `noise`, if given) and, with `grad` given (length
/// [`LinearFeedback::n_parameters`]), its exact gradient in the order `b`, then
/// `W_1, ..., W_T`.
///
/// Fails with [`QcontrolError::NoiseLength`] for noise draws of the wrong count, for an
/// open problem ([`QcontrolError::OpenSystemUnsupported`]), a law of another
/// length or observable count than the problem and `observables`
/// ([`QcontrolError::WrongControlCount`]), or observables on another qubit count.
pub fn feedback_value_and_gradient(
    ensemble: &mut Ensemble,
    observables: &[PauliString],
    law: &LinearFeedback,
    noise: Option<ShotNoise<'_>>,
    grad: Option<&mut [f64]>,
) -> Result<f64> {
    let problem = ensemble.problem().clone();
    let ops = observable_operators(&problem, observables)?;
    evaluate(&problem, ensemble, &ops, law, noise, grad)
}

/// [`feedback_value_and_gradient`] with the observables already built as operators
/// (once per run, not once per ensemble) and `problem` the ensemble's.
fn evaluate(
    problem: &ControlProblem,
    ensemble: &mut Ensemble,
    ops: &[Hamiltonian],
    law: &LinearFeedback,
    noise: Option<ShotNoise<'_>>,
    mut grad: Option<&mut [f64]>,
) -> Result<f64> {
    if problem.is_open() {
        return Err(QcontrolError::OpenSystemUnsupported {
            method: "feedback GRAPE",
        });
    }
    if law.steps() != problem.steps() {
        return Err(QcontrolError::WrongControlCount {
            expected: problem.steps(),
            found: law.steps(),
        });
    }
    if ops.len() != law.n_observables() {
        return Err(QcontrolError::WrongControlCount {
            expected: law.n_observables(),
            found: ops.len(),
        });
    }
    if let Some(g) = grad.as_deref_mut() {
        if g.len() != law.n_parameters() {
            return Err(QcontrolError::WrongControlCount {
                expected: law.n_parameters(),
                found: g.len(),
            });
        }
        g.iter_mut().for_each(|x| *x = 0.0);
    }
    if let Some(n) = noise {
        let expected = ensemble.len() * law.steps() * ops.len();
        if n.z.len() != expected {
            return Err(QcontrolError::NoiseLength {
                expected,
                found: n.z.len(),
            });
        }
        if !(n.shots.is_finite() && n.shots >= 1.0) {
            return Err(invalid("shots", n.shots, "finite, >= 1"));
        }
    }
    // Offsets of W_t in the flat parameter vector.
    let mut w_offset = vec![law.steps(); law.steps()];
    for t in 1..law.steps() {
        w_offset[t] = w_offset[t - 1] + law.weights[t - 1].len();
    }
    let mut tr = Trace::new(problem, ops.len());
    let mut total = 0.0;
    for m in 0..ensemble.len() {
        total += forward(problem, ensemble, m, law, ops, noise, &mut tr)?;
        if let Some(g) = grad.as_deref_mut() {
            backward(ensemble, m, law, ops, &w_offset, &mut tr, g)?;
        }
    }
    let inv = 1.0 / ensemble.len() as f64;
    if let Some(g) = grad {
        g.iter_mut().for_each(|x| *x *= inv);
        if let Some(index) = g.iter().position(|x| !x.is_finite()) {
            return Err(QcontrolError::NonFiniteGradient { index });
        }
    }
    let value = total * inv;
    if !value.is_finite() {
        return Err(QcontrolError::NonFiniteValue);
    }
    Ok(value)
}

/// `n` standard normal draws (Box-Muller on `rng`'s uniforms).
fn normals(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    use rand::Rng;
    (0..n)
        .map(|_| {
            // 1 - U(0, 1) is in (0, 1]: its logarithm is finite.
            let u1: f64 = 1.0 - rng.random::<f64>();
            let u2: f64 = rng.random();
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        })
        .collect()
}

/// Members per ensemble that [`feedback_grape`] evaluates in parallel. Fixed, so that the
/// sums, and every number of a run, are the same for any thread count.
const CHUNK: usize = 32;

/// `draws` as ensembles of [`CHUNK`] members, diagonalised in parallel.
fn ensembles(
    problem: &ControlProblem,
    delta: f64,
    draws: &[Perturbation],
) -> Result<Vec<Ensemble>> {
    draws
        .par_chunks(CHUNK)
        .map(|c| Ensemble::from_perturbations(problem, delta, c))
        .collect()
}

/// [`feedback_value_and_gradient`] over the members of all `chunks` (ensembles of
/// `problem`, evaluated in parallel, summed in order).
fn chunked_value(
    problem: &ControlProblem,
    chunks: &mut [Ensemble],
    ops: &[Hamiltonian],
    law: &LinearFeedback,
    noise: Option<ShotNoise<'_>>,
    grad: Option<&mut [f64]>,
) -> Result<f64> {
    let n = law.n_parameters();
    let want_grad = grad.is_some();
    let per_member = law.steps() * ops.len();
    let parts = chunks
        .par_iter_mut()
        .enumerate()
        .map(|(c, e)| {
            let mut g = vec![0.0; if want_grad { n } else { 0 }];
            let start = c * CHUNK * per_member;
            let noise = noise.map(|nz| ShotNoise {
                shots: nz.shots,
                z: nz.z.get(start..start + e.len() * per_member).unwrap_or(&[]),
            });
            let v = evaluate(problem, e, ops, law, noise, want_grad.then_some(&mut g[..]))?;
            Ok((e.len() as f64, v, g))
        })
        .collect::<Result<Vec<_>>>()?;
    let total: f64 = parts.iter().map(|(w, _, _)| w).sum();
    if let Some(grad) = grad {
        grad.iter_mut().for_each(|x| *x = 0.0);
        for (w, _, g) in &parts {
            for (x, y) in grad.iter_mut().zip(g) {
                *x += w * y;
            }
        }
        grad.iter_mut().for_each(|x| *x /= total);
    }
    Ok(parts.iter().map(|(w, v, _)| w * v).sum::<f64>() / total)
}

/// Trains a [`LinearFeedback`] on `schedule` (e.g. robust GRAPE's sequence) by Adam on
/// the mean figure of merit of `batch` fresh perturbations per update (one ChaCha8 stream
/// from `seed`), with a cosine decay of the step to 0, validating on fixed perturbations.
/// Members are evaluated in parallel on rayon's pool, in fixed chunks: the result does
/// not depend on the thread count.
///
/// Fails as [`feedback_value_and_gradient`] does, and for a schedule of another length
/// than the problem or outside its bounds.
pub fn feedback_grape(
    problem: &ControlProblem,
    observables: &[PauliString],
    schedule: &[f64],
    config: &FeedbackGrapeConfig,
) -> Result<FeedbackGrapeResult> {
    let p = config.params();
    problem.check_initial_controls(schedule)?;
    let mut law = LinearFeedback::open_loop(schedule, observables.len(), problem.bounds())?;
    let ops = observable_operators(problem, observables)?;
    let (dim, k) = (problem.dim(), problem.n_controls());
    let draws = sample_perturbations(
        dim,
        k,
        p.validation,
        p.seed.wrapping_add(VALIDATION_SEED_OFFSET),
    )?;
    let mut validation = ensembles(problem, p.delta, &draws)?;
    let per_member = schedule.len() * observables.len();
    let shots = p.shots.map(|s| s as f64);
    // The validation's noise is fixed for the run, like its perturbations.
    let validation_z = match shots {
        Some(_) => normals(
            &mut ChaCha8Rng::seed_from_u64(p.seed.wrapping_add(2 * VALIDATION_SEED_OFFSET)),
            p.validation * per_member,
        ),
        None => Vec::new(),
    };
    let mut z = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
    let n = law.n_parameters();
    let (mut grad, mut m1, mut m2) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let (beta1, beta2, eps) = (0.9_f64, 0.999_f64, 1e-8);
    // beta^t, kept as running products (no integer power of the iteration count).
    let (mut b1t, mut b2t) = (1.0, 1.0);
    let mut step = vec![0.0; n];
    let mut curve = Vec::new();
    for it in 0..=p.iterations {
        if it % p.validate_every == 0 || it == p.iterations {
            curve.push(ValidationPoint {
                iteration: it,
                trajectories: it * p.batch,
                value: chunked_value(
                    problem,
                    &mut validation,
                    &ops,
                    &law,
                    shots.map(|shots| ShotNoise {
                        shots,
                        z: &validation_z,
                    }),
                    None,
                )?,
            });
        }
        if it == p.iterations {
            break;
        }
        let draws = (0..p.batch)
            .map(|_| Perturbation::random(dim, k, &mut rng))
            .collect::<Result<Vec<_>>>()?;
        let mut batch = ensembles(problem, p.delta, &draws)?;
        if shots.is_some() {
            z = normals(&mut rng, p.batch * per_member);
        }
        let noise = shots.map(|shots| ShotNoise { shots, z: &z });
        chunked_value(problem, &mut batch, &ops, &law, noise, Some(&mut grad))?;
        // Adam, ascending; the step follows a cosine from learning_rate to 0.
        let lr = 0.5
            * p.learning_rate
            * (1.0 + (std::f64::consts::PI * it as f64 / p.iterations as f64).cos());
        b1t *= beta1;
        b2t *= beta2;
        let (c1, c2) = (1.0 - b1t, 1.0 - b2t);
        for i in 0..n {
            m1[i] = beta1 * m1[i] + (1.0 - beta1) * grad[i];
            m2[i] = beta2 * m2[i] + (1.0 - beta2) * grad[i] * grad[i];
            step[i] = (m1[i] / c1) / ((m2[i] / c2).sqrt() + eps);
        }
        law.add_scaled(&step, lr);
    }
    Ok(FeedbackGrapeResult { law, curve })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::ControlProblem;

    fn pauli(label: &str, n: usize) -> PauliString {
        PauliString::parse(label, n).unwrap()
    }

    /// A law with every parameter set from a fixed pattern, so the history matters.
    fn busy_law(schedule: &[f64], m: usize, bounds: Bounds) -> LinearFeedback {
        let mut law = LinearFeedback::open_loop(schedule, m, bounds).unwrap();
        let dir: Vec<f64> = (0..law.n_parameters())
            .map(|i| ((i * 7 + 3) % 11) as f64 / 11.0 - 0.5)
            .collect();
        law.add_scaled(&dir, 0.2);
        law
    }

    /// Central finite differences of the mean value against the exact gradient.
    fn check_gradient(
        problem: &ControlProblem,
        observables: &[PauliString],
        delta: f64,
        shots: Option<f64>,
    ) {
        let schedule: Vec<f64> = (0..problem.steps())
            .map(|t| 0.6 * ((t as f64) * 1.3).sin() + 0.2)
            .collect();
        let law = busy_law(&schedule, observables.len(), problem.bounds());
        let mut ens = Ensemble::sampled(problem, delta, 3, 11).unwrap();
        let z = normals(
            &mut ChaCha8Rng::seed_from_u64(5),
            3 * problem.steps() * observables.len(),
        );
        let noise = shots.map(|shots| ShotNoise { shots, z: &z });
        let mut grad = vec![0.0; law.n_parameters()];
        feedback_value_and_gradient(&mut ens, observables, &law, noise, Some(&mut grad)).unwrap();
        let h = 1e-6;
        let mut largest: f64 = 0.0;
        for i in (0..law.n_parameters()).step_by(3) {
            let mut e = vec![0.0; law.n_parameters()];
            e[i] = 1.0;
            let (mut up, mut down) = (law.clone(), law.clone());
            up.add_scaled(&e, h);
            down.add_scaled(&e, -h);
            let fd = (feedback_value_and_gradient(&mut ens, observables, &up, noise, None)
                .unwrap()
                - feedback_value_and_gradient(&mut ens, observables, &down, noise, None).unwrap())
                / (2.0 * h);
            assert!(
                (fd - grad[i]).abs() < 1e-7 + 1e-5 * fd.abs(),
                "parameter {i}: exact {} vs fd {fd}",
                grad[i]
            );
            largest = largest.max(fd.abs());
        }
        // Not a vacuous match: the weights on the history have a gradient.
        assert!(largest > 1e-3, "largest {largest}");
    }

    #[test]
    fn fidelity_gradient_matches_finite_differences() {
        let problem = ControlProblem::spin_chain(2, 8).unwrap();
        check_gradient(
            &problem,
            &[pauli("Z1", 2), pauli("X1 X2", 2), pauli("Y2", 2)],
            0.2,
            None,
        );
    }

    #[test]
    fn gradient_through_shot_noise_matches_finite_differences() {
        // 20 shots: noise of order 0.2, whose dependence on o the gradient must follow.
        let problem = ControlProblem::spin_chain(2, 8).unwrap();
        check_gradient(
            &problem,
            &[pauli("Z1", 2), pauli("X1 X2", 2)],
            0.2,
            Some(20.0),
        );
    }

    #[test]
    fn energy_gradient_matches_finite_differences() {
        let problem = ControlProblem::qaoa(3, &[0.3, 0.8, 0.5], 3).unwrap();
        check_gradient(&problem, &[pauli("Z1 Z2", 3), pauli("X3", 3)], 0.1, None);
    }

    #[test]
    fn the_open_loop_law_scores_as_its_schedule() {
        let problem = ControlProblem::spin_chain(2, 8).unwrap();
        let schedule = [0.3, -0.7, 1.1, 0.2, -0.4, 0.9, 0.5, -1.2];
        let law = LinearFeedback::open_loop(&schedule, 2, problem.bounds()).unwrap();
        let mut ens = Ensemble::sampled(&problem, 0.2, 5, 3).unwrap();
        let obs = [pauli("Z1", 2), pauli("X2", 2)];
        let v = feedback_value_and_gradient(&mut ens, &obs, &law, None, None).unwrap();
        assert!((v - ens.value(&schedule).unwrap()).abs() < 1e-12);
        assert_eq!(law.n_parameters(), 8 + 2 * 28);
        assert_eq!(law.action(2, &[0.1, 0.2, 0.3, 0.4]).unwrap(), 1.1);
    }

    #[test]
    fn feedback_grape_improves_on_its_schedule_and_repeats() {
        // The 2-qubit chain at d = 0.3 from a poor sequence: a short run must lift the
        // validation mean well above the sequence's, the same way on 1 and 3 threads
        // (batches of 80 are three chunks).
        let problem = ControlProblem::spin_chain(2, 6).unwrap();
        let schedule = [0.5, 0.5, 0.5, 0.5, 0.5, 0.5];
        let obs = [pauli("Z1 Z2", 2), pauli("X1", 2)];
        let config = FeedbackGrapeParams {
            delta: 0.3,
            iterations: 60,
            batch: 80,
            learning_rate: 0.05,
            seed: 4,
            validation: 50,
            validate_every: 20,
            shots: None,
        }
        .check()
        .unwrap();
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| feedback_grape(&problem, &obs, &schedule, &config).unwrap())
        };
        let r = on(1);
        let iterations: Vec<usize> = r.curve.iter().map(|p| p.iteration).collect();
        assert_eq!(iterations, [0, 20, 40, 60]);
        let (first, last) = (r.curve[0].value, r.curve[3].value);
        assert!(last > first + 0.1, "{first} -> {last}");
        assert_eq!(on(3), r);
    }

    #[test]
    fn bad_settings_and_inputs_are_named() {
        let bad = |f: fn(&mut FeedbackGrapeParams), name: &str| {
            let mut p = FeedbackGrapeParams::default();
            f(&mut p);
            match p.check() {
                Err(QcontrolError::InvalidParameter { name: n, .. }) => assert_eq!(n, name),
                other => panic!("expected InvalidParameter({name}), got {other:?}"),
            }
        };
        bad(|p| p.delta = -0.1, "delta");
        bad(|p| p.iterations = 0, "iterations");
        bad(|p| p.batch = 0, "batch");
        bad(|p| p.learning_rate = f64::NAN, "learning_rate");
        bad(|p| p.validation = 0, "validation");
        bad(|p| p.validate_every = 0, "validate_every");
        let problem = ControlProblem::spin_chain(2, 4).unwrap();
        let config = FeedbackGrapeParams::default().check().unwrap();
        let obs = [pauli("Z1", 2)];
        assert!(matches!(
            feedback_grape(&problem, &obs, &[0.1; 3], &config),
            Err(QcontrolError::WrongControlCount { .. })
        ));
        assert!(matches!(
            feedback_grape(&problem, &[], &[0.1; 4], &config),
            Err(QcontrolError::Empty { .. })
        ));
        assert!(matches!(
            feedback_grape(&problem, &[pauli("Z3", 3)], &[0.1; 4], &config),
            Err(QcontrolError::QubitMismatch { .. })
        ));
        let law = LinearFeedback::open_loop(&[0.1; 4], 1, problem.bounds()).unwrap();
        assert!(law.action(4, &[0.0; 4]).is_err());
        assert!(law.action(1, &[0.0; 2]).is_err());
        assert!(law.action(1, &[f64::NAN]).is_err());
        assert!(LinearFeedback::open_loop(&[], 1, problem.bounds()).is_err());
    }
}
