//! SGD as in Zhang et al. 2019 (npj Quantum Inf. 5, 85): random-direction central
//! finite-difference gradient steps.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use crate::ensemble::Ensemble;
use crate::grape::{OptimResult, OptimStatus, invalid};
use crate::{QcontrolError, Result};

/// Unchecked SGD hyperparameters (defaults: Zhang et al.'s settings).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SgdParams {
    /// Number of updates (`>= 1`; default 500).
    pub iterations: usize,
    /// Finite-difference step `h` along the direction (finite, `> 0`; default 0.01).
    pub fd_step: f64,
    /// Learning rate `eta` (finite, `> 0`; default 0.01).
    pub learning_rate: f64,
}

impl Default for SgdParams {
    fn default() -> Self {
        Self {
            iterations: 500,
            fd_step: 0.01,
            learning_rate: 0.01,
        }
    }
}

/// Validated [`SgdParams`].
#[derive(Clone, Debug, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
// Deserialising goes through the params and `check()`, so a config is always valid.
#[cfg_attr(feature = "serde", serde(try_from = "SgdParams", into = "SgdParams"))]
pub struct SgdConfig {
    params: SgdParams,
}

impl SgdParams {
    /// Validates every field.
    pub fn check(self) -> Result<SgdConfig> {
        if self.iterations == 0 {
            return Err(invalid("iterations", 0.0, ">= 1"));
        }
        if !(self.fd_step.is_finite() && self.fd_step > 0.0) {
            return Err(invalid("fd_step", self.fd_step, "finite, > 0"));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(invalid("learning_rate", self.learning_rate, "finite, > 0"));
        }
        Ok(SgdConfig { params: self })
    }
}

impl TryFrom<SgdParams> for SgdConfig {
    type Error = QcontrolError;
    fn try_from(p: SgdParams) -> Result<Self> {
        p.check()
    }
}

impl From<SgdConfig> for SgdParams {
    fn from(c: SgdConfig) -> Self {
        c.params
    }
}

impl SgdConfig {
    /// The validated parameters.
    pub fn params(&self) -> &SgdParams {
        &self.params
    }
}

/// Maximises the mean figure of merit of `ensemble` from `initial`: each iteration draws
/// `v ~ U(0,1)^n` (from `ChaCha8Rng::seed_from_u64(seed)`), estimates the directional
/// derivative `g = (J(t + h v) - J(t - h v)) / (2h)` and steps `t <- clip(t + eta g v)`
/// (projection onto the bounds). Returns the final iterate (status
/// [`OptimStatus::Completed`]).
pub fn sgd(
    ensemble: &mut Ensemble,
    initial: &[f64],
    config: &SgdConfig,
    seed: u64,
) -> Result<OptimResult> {
    let problem = ensemble.problem().clone();
    problem.check_initial_controls(initial)?;
    let SgdParams {
        iterations,
        fd_step: h,
        learning_rate: eta,
    } = config.params;
    let bounds = problem.bounds();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = initial.to_vec();
    let mut v = vec![0.0; t.len()];
    let mut probe = vec![0.0; t.len()];
    for _ in 0..iterations {
        v.iter_mut().for_each(|x| *x = rng.random::<f64>());
        probe
            .iter_mut()
            .zip(&t)
            .zip(&v)
            .for_each(|((p, t), v)| *p = t + h * v);
        let up = ensemble.value(&probe)?;
        probe
            .iter_mut()
            .zip(&t)
            .zip(&v)
            .for_each(|((p, t), v)| *p = t - h * v);
        let down = ensemble.value(&probe)?;
        let g = (up - down) / (2.0 * h);
        if !g.is_finite() {
            return Err(QcontrolError::NonFiniteValue);
        }
        t.iter_mut()
            .zip(&v)
            .for_each(|(t, v)| *t = bounds.clamp(*t + eta * g * v));
    }
    let value = ensemble.value(&t)?;
    Ok(OptimResult {
        controls: t,
        value,
        iterations: iterations as u64,
        evaluations: 2 * iterations as u64 + 1,
        status: OptimStatus::Completed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::ControlProblem;

    #[test]
    fn params_are_validated() {
        for (p, name) in [
            (
                SgdParams {
                    iterations: 0,
                    ..Default::default()
                },
                "iterations",
            ),
            (
                SgdParams {
                    fd_step: 0.0,
                    ..Default::default()
                },
                "fd_step",
            ),
            (
                SgdParams {
                    learning_rate: f64::NAN,
                    ..Default::default()
                },
                "learning_rate",
            ),
        ] {
            match p.check() {
                Err(QcontrolError::InvalidParameter { name: n, .. }) => assert_eq!(n, name),
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn sgd_improves_the_fidelity_and_is_reproducible() {
        let p = ControlProblem::single_qubit().unwrap();
        let mut ens = Ensemble::nominal(&p).unwrap();
        let c0 = p.random_controls(&mut ChaCha8Rng::seed_from_u64(8));
        let f0 = p.evaluate(&c0).unwrap();
        let cfg = SgdConfig::default();
        let a = sgd(&mut ens, &c0, &cfg, 42).unwrap();
        let b = sgd(&mut ens, &c0, &cfg, 42).unwrap();
        assert_eq!(a, b);
        // An independent NumPy/SciPy run of the same update on this problem (10 random
        // starts, rng = np.random.default_rng(0)) ended at F > 0.99999 every time:
        //   F = lambda t: |<tgt| prod_k expm(-1j t_k H[k%2]) |0>|^2
        //   for i in range(500): v = rng.uniform(0,1,20)
        //       g = (F(t+0.01v) - F(t-0.01v))/0.02; t = clip(t + 0.01 g v, -5, 5)
        assert!(
            a.value > 0.999 && a.value > f0 + 0.05,
            "F0 = {f0}, F = {}",
            a.value
        );
        assert!((p.evaluate(&a.controls).unwrap() - a.value).abs() < 1e-12);
        assert!(a.controls.iter().all(|t| (-5.0..=5.0).contains(t)));
    }
}
