//! Krotov-style sequential update with a monotonicity safeguard.

use qsim::StateVector;

use crate::ensemble::Ensemble;
use crate::grape::{OptimResult, OptimStatus, invalid};
use crate::problem::Objective;
use crate::{QcontrolError, Result};

/// Unchecked Krotov hyperparameters.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct KrotovParams {
    /// Number of sweeps (`>= 1`; default 500 as in Zhang et al.).
    pub iterations: usize,
    /// Initial step `lambda` of each sequential update `t_k += lambda g_k` (finite,
    /// `> 0`; default 1).
    pub step: f64,
    /// How often a rejected step is halved before `t_k` is left unchanged (default 30).
    pub max_halvings: u32,
    /// Stop once the figure of merit reaches `1 - target_tolerance` (finite, `>= 0`;
    /// default `1e-12`).
    pub target_tolerance: f64,
}

impl Default for KrotovParams {
    fn default() -> Self {
        Self {
            iterations: 500,
            step: 1.0,
            max_halvings: 30,
            target_tolerance: 1e-12,
        }
    }
}

/// Validated [`KrotovParams`].
#[derive(Clone, Debug, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
// Deserialising goes through the params and `check()`, so a config is always valid.
#[cfg_attr(
    feature = "serde",
    serde(try_from = "KrotovParams", into = "KrotovParams")
)]
pub struct KrotovConfig {
    params: KrotovParams,
}

impl KrotovParams {
    /// Validates every field.
    pub fn check(self) -> Result<KrotovConfig> {
        if self.iterations == 0 {
            return Err(invalid("iterations", 0.0, ">= 1"));
        }
        if !(self.step.is_finite() && self.step > 0.0) {
            return Err(invalid("step", self.step, "finite, > 0"));
        }
        if !(self.target_tolerance.is_finite() && self.target_tolerance >= 0.0) {
            return Err(invalid(
                "target_tolerance",
                self.target_tolerance,
                "finite, >= 0",
            ));
        }
        Ok(KrotovConfig { params: self })
    }
}

impl TryFrom<KrotovParams> for KrotovConfig {
    type Error = QcontrolError;
    fn try_from(p: KrotovParams) -> Result<Self> {
        p.check()
    }
}

impl From<KrotovConfig> for KrotovParams {
    fn from(c: KrotovConfig) -> Self {
        c.params
    }
}

impl KrotovConfig {
    /// The validated parameters.
    pub fn params(&self) -> &KrotovParams {
        &self.params
    }
}

/// A Krotov run: the result and the figure of merit after every sweep (non-decreasing).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct KrotovResult {
    /// Final controls, value, sweeps done and status.
    pub result: OptimResult,
    /// `history[0]` is the initial value, `history[s]` the value after sweep `s`.
    pub history: Vec<f64>,
}

/// Krotov-style sequential optimisation of the mean fidelity of `ensemble` (fidelity
/// objectives of closed problems only: [`QcontrolError::UnsupportedObjective`] for an
/// energy objective, [`QcontrolError::OpenSystemUnsupported`] with decoherence, where the
/// per-step fidelity is no longer the overlap of two pure states). Each sweep back-propagates the target with the current controls,
/// `|phi_k> = U_{k+1}^dagger ... U_n^dagger |target>`, then walks forward: with the
/// freshly propagated `|psi_{k-1}>` (earlier controls already updated) the fidelity as a
/// function of `t_k` alone is exactly `f(t) = |<phi_k| e^{-i t H_k} |psi_{k-1}>|^2`, so
/// the update `t_k <- clip(t_k + lambda g_k)`, `g_k = f'(t_k) = 2 Im(conj(a) <phi_k|H_k|psi_k>)`,
/// is accepted only if `f` does not decrease (else `lambda` is halved). The fidelity
/// therefore never decreases.
pub fn krotov(
    ensemble: &mut Ensemble,
    initial: &[f64],
    config: &KrotovConfig,
) -> Result<KrotovResult> {
    let problem = ensemble.problem().clone();
    if let Objective::Energy { .. } = problem.objective() {
        return Err(QcontrolError::UnsupportedObjective {
            method: "krotov",
            objective: "energy",
        });
    }
    if problem.is_open() {
        return Err(QcontrolError::OpenSystemUnsupported { method: "krotov" });
    }
    problem.check_initial_controls(initial)?;
    let p = &config.params;
    let n = initial.len();
    let members = ensemble.len();
    let bounds = problem.bounds();
    let init = problem.initial().clone();
    let mut chis = vec![vec![init.clone(); n + 1]; members];
    let mut fwd = vec![init.clone(); members];
    let mut trial = vec![init.clone(); members];
    let mut t = initial.to_vec();
    let mut value = ensemble.value(&t)?;
    let mut history = vec![value];
    let mut status = OptimStatus::Completed;
    let mut sweeps = 0;
    let mut evaluations = 1u64;
    let target = 1.0 - p.target_tolerance;
    if value >= target {
        status = OptimStatus::Converged;
    }
    while sweeps < p.iterations && status != OptimStatus::Converged {
        for (m, c) in chis.iter_mut().enumerate() {
            ensemble.costates_into(m, &t, c)?;
        }
        fwd.iter_mut().try_for_each(|f| f.copy_from(&init))?;
        for k in 0..n {
            // f(t_k) and its derivative at the current value.
            let mut f0 = 0.0;
            let mut g = 0.0;
            for m in 0..members {
                trial[m].copy_from(&fwd[m])?;
                ensemble.apply_step(m, k, t[k], &mut trial[m])?;
                let chi = &chis[m][k + 1];
                let a = chi.inner(&trial[m])?;
                let z = ensemble.matrix_element(m, k, chi, &trial[m])?;
                f0 += a.norm_sqr();
                g += 2.0 * (a.conj() * z).im;
            }
            let inv = 1.0 / members as f64;
            f0 *= inv;
            g *= inv;
            if !g.is_finite() {
                return Err(QcontrolError::NonFiniteGradient { index: k });
            }
            let mut lambda = p.step;
            let mut chosen = t[k];
            for _ in 0..=p.max_halvings {
                let cand = bounds.clamp(t[k] + lambda * g);
                if cand == t[k] {
                    break;
                }
                let f1 = mean_overlap(ensemble, &chis, &fwd, &mut trial, k, cand)?;
                evaluations += 1;
                if f1 >= f0 {
                    chosen = cand;
                    break;
                }
                lambda *= 0.5;
            }
            t[k] = chosen;
            for (m, f) in fwd.iter_mut().enumerate() {
                ensemble.apply_step(m, k, chosen, f)?;
            }
        }
        sweeps += 1;
        value = ensemble.value(&t)?;
        evaluations += 1;
        history.push(value);
        if value >= target {
            status = OptimStatus::Converged;
        }
    }
    Ok(KrotovResult {
        result: OptimResult {
            controls: t,
            value,
            iterations: sweeps as u64,
            evaluations,
            status,
        },
        history,
    })
}

/// `mean_m |<phi^m_{k+1}| e^{-i t H^m_k} |psi^m_k>|^2`.
fn mean_overlap(
    ensemble: &mut Ensemble,
    chis: &[Vec<StateVector>],
    fwd: &[StateVector],
    trial: &mut [StateVector],
    k: usize,
    t: f64,
) -> Result<f64> {
    let mut f = 0.0;
    for m in 0..fwd.len() {
        trial[m].copy_from(&fwd[m])?;
        ensemble.apply_step(m, k, t, &mut trial[m])?;
        f += chis[m][k + 1].inner(&trial[m])?.norm_sqr();
    }
    Ok(f / fwd.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::ControlProblem;
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::SeedableRng;

    #[test]
    fn params_are_validated() {
        for (p, name) in [
            (
                KrotovParams {
                    iterations: 0,
                    ..Default::default()
                },
                "iterations",
            ),
            (
                KrotovParams {
                    step: -1.0,
                    ..Default::default()
                },
                "step",
            ),
            (
                KrotovParams {
                    target_tolerance: f64::INFINITY,
                    ..Default::default()
                },
                "target_tolerance",
            ),
        ] {
            match p.check() {
                Err(QcontrolError::InvalidParameter { name: n, .. }) => assert_eq!(n, name),
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn krotov_is_monotone_and_converges_on_one_qubit() {
        let p = ControlProblem::single_qubit().unwrap();
        let cfg = KrotovParams {
            iterations: 200,
            ..Default::default()
        }
        .check()
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut ens = Ensemble::nominal(&p).unwrap();
        let c0 = p.random_controls(&mut rng);
        let r = krotov(&mut ens, &c0, &cfg).unwrap();
        assert!((r.history[0] - p.evaluate(&c0).unwrap()).abs() < 1e-12);
        for w in r.history.windows(2) {
            assert!(
                w[1] >= w[0] - 1e-12,
                "fidelity decreased: {} -> {}",
                w[0],
                w[1]
            );
        }
        assert!(r.result.value > 0.99, "F = {}", r.result.value);
        assert!((p.evaluate(&r.result.controls).unwrap() - r.result.value).abs() < 1e-12);
    }

    #[test]
    fn krotov_is_monotone_on_a_perturbed_two_qubit_ensemble() {
        let p = ControlProblem::two_qubit().unwrap();
        let cfg = KrotovParams {
            iterations: 20,
            ..Default::default()
        }
        .check()
        .unwrap();
        let mut ens = Ensemble::sampled(&p, 0.1, 3, 9).unwrap();
        let c0 = p.random_controls(&mut ChaCha8Rng::seed_from_u64(10));
        let r = krotov(&mut ens, &c0, &cfg).unwrap();
        for w in r.history.windows(2) {
            assert!(w[1] >= w[0] - 1e-12);
        }
        assert!(r.history.last().unwrap() > &(r.history[0] + 0.01));
    }

    #[test]
    fn krotov_rejects_energy_objectives() {
        let p = ControlProblem::qaoa(3, &[0.2, 0.5, 0.9], 2).unwrap();
        let mut ens = Ensemble::nominal(&p).unwrap();
        assert!(matches!(
            krotov(&mut ens, &[0.1; 4], &KrotovConfig::default()),
            Err(QcontrolError::UnsupportedObjective { .. })
        ));
    }

    #[test]
    fn krotov_is_monotone_with_three_controls() {
        let p = crate::problem::fixtures::ghz3();
        let cfg = KrotovParams {
            iterations: 30,
            ..Default::default()
        }
        .check()
        .unwrap();
        let mut ens = Ensemble::sampled(&p, 0.05, 2, 3).unwrap();
        let c0 = p.random_controls(&mut ChaCha8Rng::seed_from_u64(14));
        let r = krotov(&mut ens, &c0, &cfg).unwrap();
        for w in r.history.windows(2) {
            assert!(w[1] >= w[0] - 1e-12);
        }
        assert!(
            r.history.last().unwrap() > &(r.history[0] + 0.05),
            "{:?}",
            r.history
        );
        assert!((ens.value(&r.result.controls).unwrap() - r.result.value).abs() < 1e-12);
    }

    #[test]
    fn krotov_rejects_open_problems() {
        let dec = qsim::Decoherence::uniform(1, qsim::CoherenceTimes::new(20.0, 10.0)).unwrap();
        let p = ControlProblem::single_qubit()
            .unwrap()
            .with_decoherence(Some(dec))
            .unwrap();
        let mut ens = Ensemble::nominal(&p).unwrap();
        assert_eq!(
            krotov(&mut ens, &[0.1; 20], &KrotovConfig::default()).unwrap_err(),
            QcontrolError::OpenSystemUnsupported { method: "krotov" }
        );
    }
}
